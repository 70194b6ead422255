"""A pose-only evaluation (Table 7's jobs) gives exactly the pose rows of the full evaluation."""
import pandas as pd


def test_pose_only_rows_equal_the_full_evaluations(training_world, reference_run, tmp_path):
    args = training_world.evaluate_args(reference_run)
    out = tmp_path / "pose.csv"
    args[args.index("--out") + 1] = str(out)
    training_world.check([*args, "--pose-only"])
    full = pd.read_csv(reference_run / "eval.csv", keep_default_na=False)
    pose = pd.read_csv(out, keep_default_na=False)
    assert set(pose["metric"]) == {"mean_m", "median_m"}  # known orientation: no heading rows
    assert set(pose["method"]) == {"cbev", "centre_guess"}
    expected = full[full["metric"].isin(["mean_m", "median_m"]) & (full["variant"] == "")]
    key = ["method", "metric"]
    assert (pose.sort_values(key)[key + ["value"]].to_numpy().tolist()
            == expected.sort_values(key)[key + ["value"]].to_numpy().tolist())
