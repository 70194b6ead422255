"""The paper's figures: each one built on handmade inputs (a tiny prepared dataset, tiny random models),
written as a valid PNG and PDF, byte-identical when built twice, and drawn from the right numbers."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from PIL import Image

from cbev.cli import main
from cbev.config import load_config, prior_temperature
from cbev.data.dataset import PreparedData, fixed_test_headings, roll_heading, to_tensor
from cbev.errors import ConfigError, DataError
from cbev.inference import bev_maps, load_model
from cbev.io import torch_save, write_csv
from cbev.report.figures import FIGURES, make_figure, parse_prepared
from cbev.report.figures.bev_illustration import pca3
from cbev.report.figures.dataset_maps import draw_dataset_maps, query_roles
from cbev.report.figures.inference import bev_stages, pose_examples, rerank_examples
from cbev.report.figures.summary_bars import draw_summary_bars, measured_r1, published_r1
from cbev.report.figures.training_curves import draw_training_curves
from cbev.report.training_logs import read_training_logs
from cbev.report.published import load_published
from cbev.results import RESULT_COLUMNS
from cbev.models.factory import build_model, embed

REPO = Path(__file__).resolve().parents[1]
PANO_HW, AERIAL_PX = (32, 64), 32
CITIES = {"Chicago": (41.878, -87.630), "Seattle": (47.606, -122.332)}
M_PER_PX_NATIVE = 0.111


@pytest.fixture(scope="module")
def config() -> dict:
    cfg = load_config([REPO / "config" / "smoke.yaml"])
    cfg["device"] = "cpu"
    return cfg


def write_tiny_vigor(folder: Path, seed: int = 0) -> Path:
    """A prepared VIGOR folder by hand: per city a 3 x 3 grid of aerials and 3 panoramas in its central
    search regions, random images; the columns of data/prepared/vigor/*.csv."""
    rng = np.random.default_rng(seed)
    refs, queries = [], []
    for city, (lat0, lon0) in CITIES.items():
        first = len(refs)
        for i in range(3):
            for j in range(3):
                lat, lon = lat0 - i * 3e-4, lon0 + j * 4e-4
                name = f"satellite_{lat}_{lon}.png"
                refs.append({"name": name, "path": f"{city}/satellite/{name}",
                             "lat": lat, "lon": lon, "city": city, "zoom": 20, "native_px": 640,
                             "m_per_px": M_PER_PX_NATIVE, "side_m": 640 * M_PER_PX_NATIVE, "train_same": True,
                             "test_same": True, "train_cross": city == "Seattle", "test_cross": city == "Chicago",
                             "m_per_px_stage1": 640 * M_PER_PX_NATIVE / AERIAL_PX,
                             "m_per_px_stage2": 2.0, "m_per_px_cross": 2.2})
        for k in range(3):
            pos = first + int(rng.integers(9))
            row, col = rng.uniform(160, 480, size=2)
            ref = refs[pos]
            queries.append({"name": f"pano{city}{k},{ref['lat']},{ref['lon']},.jpg",
                            "path": f"{city}/panorama/pano{city}{k}.jpg", "lat": ref["lat"] + 1e-5 * (k - 1),
                            "lon": ref["lon"] - 1e-5 * (k - 1), "city": city, "pos": pos, "semi": "",
                            "cam_row": row, "cam_col": col, "split_same": ["test", "test", "train"][k],
                            "split_cross": "test" if city == "Chicago" else "train",
                            "cam_row_stage1": row * AERIAL_PX / 640, "cam_col_stage1": col * AERIAL_PX / 640,
                            "cam_row_stage2": 16 + (row - 320) * M_PER_PX_NATIVE / 2.0,
                            "cam_col_stage2": 16 + (col - 320) * M_PER_PX_NATIVE / 2.0})
    folder.mkdir(parents=True, exist_ok=True)
    write_csv(pd.DataFrame(queries), folder / "queries.csv")
    write_csv(pd.DataFrame(refs), folder / "references.csv")
    np.save(folder / "pano.npy", rng.integers(0, 256, size=(len(queries), *PANO_HW, 3), dtype=np.uint8))
    for name in ("aerial_stage1", "aerial_stage2", "aerial_cross"):
        np.save(folder / f"{name}.npy", rng.integers(0, 256, size=(len(refs), AERIAL_PX, AERIAL_PX, 3), dtype=np.uint8))
    return folder


def write_locations(folder: Path, n: int, lat0: float, lon0: float, splits: dict[str, list[str]]) -> Path:
    """queries.csv / references.csv with locations and split columns only (what dataset_maps reads)."""
    rng = np.random.default_rng(n)
    lat, lon = lat0 + rng.uniform(0, 0.01, n), lon0 + rng.uniform(0, 0.01, n)
    folder.mkdir(parents=True, exist_ok=True)
    write_csv(pd.DataFrame({"lat": lat, "lon": lon, "city": "", **splits}), folder / "queries.csv")
    write_csv(pd.DataFrame({"lat": lat, "lon": lon, "city": ""}), folder / "references.csv")
    return folder


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, config) -> dict:
    """The tiny VIGOR folder and random stage-1 / stage-2 models (unknown and known orientation)."""
    base = tmp_path_factory.mktemp("figures")
    out = {"vigor": write_tiny_vigor(base / "prepared" / "vigor")}
    with torch.random.fork_rng(devices=[]):  # layer initialisation draws from the global generator
        torch.manual_seed(0)
        for stage, orientation in (("stage1", "unknown"), ("stage2", "unknown"), ("stage2", "known")):
            model = build_model(stage, config["model"], "vigor", orientation)
            path = base / "models" / orientation / stage / "model.pt"
            torch_save({"model": model.state_dict(), "stage": stage, "model_config": config["model"],
                        "dataset": "vigor", "benchmark": "same", "orientation": orientation}, path)
            out[f"{stage}_{orientation}"] = path
    return out


def check_outputs(png: Path, pdf: Path, min_size: tuple[int, int] = (600, 300)) -> None:
    assert png.is_file() and pdf.is_file()
    with Image.open(png) as image:
        image.verify()
    with Image.open(png) as image:
        assert image.format == "PNG" and image.width >= min_size[0] and image.height >= min_size[1]
        assert image.width <= 4000 and image.height <= 4000
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")
    assert b"CreationDate" not in data  # the clock would make the bytes differ


def build_twice(tmp_path: Path, name: str, config: dict, **kwargs) -> tuple[Path, Path]:
    """Build figure `name` into two folders; assert both files are byte-identical; return the first pair."""
    first = make_figure(name, config, tmp_path / "a" / f"{name}.png", **kwargs)
    second = make_figure(name, config, tmp_path / "b" / f"{name}.png", **kwargs)
    for a, b in zip(first, second):
        assert a.read_bytes() == b.read_bytes(), f"{a.name} differs between two identical runs"
    assert [p.name for p in first] == [f"{name}.png", f"{name}.pdf"]
    assert not list((tmp_path / "a").glob(".*.tmp"))  # atomic writes leave no temporary file
    return first


# ------------------------------------------------------------------------------------ summary_bars
def our_rows(value: dict[tuple[str, str, str, str], float], source: str = "synthetic") -> pd.DataFrame:
    rows = [{"dataset": d, "split": s, "orientation": o, "method": m, "variant": "", "metric": "r1", "value": v,
             "r1p_convention": "sample4geo", "labels": "corrected", "seed": 0, "config_hash": "x",
             "data_source": source, "flavour": "smoke"} for (d, s, o, m), v in value.items()]
    return pd.DataFrame(rows, columns=RESULT_COLUMNS)


def test_summary_bars_published_order_and_values():
    pub = load_published()
    same = published_r1(pub, "vigor", "same", "known")
    assert list(same["label"]) == ["SAFA", "TransGeo", "SAIG", "Sample4Geo", "Baseline", "C-BEV"]
    assert list(same["value"]) == [33.93, 61.48, 65.23, 77.86, 78.25, 87.49]  # Table 1
    cvusa = published_r1(pub, "cvusa", "main", "known").set_index("method")
    # GeoDTR and SAIG are published with and without the polar transform: the better one, daggered.
    assert cvusa.loc["GeoDTR", "label"] == "GeoDTR\u2020" and cvusa.loc["GeoDTR", "value"] == 95.43
    assert cvusa.loc["SAIG", "value"] == 96.34 and cvusa.loc["DSM", "label"] == "DSM"
    assert published_r1(pub, "cvact", "test", "unknown")["method"].tolist() == ["baseline", "cbev"]


def test_summary_bars_with_our_results(tmp_path, config):
    ours = our_rows({("vigor", "same", "unknown", "cbev"): 40.0, ("vigor", "same", "unknown", "baseline"): 20.0,
                     ("cvact", "test", "known", "cbev"): 55.0})
    seed1 = our_rows({("vigor", "same", "unknown", "cbev"): 50.0}).assign(seed=1)
    write_csv(pd.concat([ours, seed1]), tmp_path / "table1.csv")
    m = measured_r1(pd.concat([ours, seed1]), "vigor", "same", "unknown")
    assert m["method"].tolist() == ["baseline", "cbev"] and m["value"].tolist() == [20.0, 45.0]  # mean of seeds
    png, pdf = build_twice(tmp_path, "summary_bars", config,
                           results=[tmp_path / "table1.csv", tmp_path / "missing_table2.csv"])
    check_outputs(png, pdf, (1200, 600))
    fig = draw_summary_bars(load_published(), pd.concat([ours, seed1]))
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "C-BEV (ours, synthetic data)" in labels and "Baseline (paper)" in labels
    assert len(fig.axes) == 10  # 5 benchmarks x 2 orientations


def test_summary_bars_paper_only_and_real_label():
    labels = [t.get_text() for t in draw_summary_bars(load_published(), None).legends[0].get_texts()]
    assert not any("ours" in t for t in labels)
    real = our_rows({("cvusa", "main", "known", "cbev"): 90.0}, source="real")
    labels = [t.get_text() for t in draw_summary_bars(load_published(), real).legends[0].get_texts()]
    assert "C-BEV (ours)" in labels and not any("synthetic" in t for t in labels)


# ------------------------------------------------------------------------------------ dataset_maps
def test_dataset_maps(tmp_path, tiny, config):
    cvusa = write_locations(tmp_path / "cvusa", 12, 40.0, -100.0, {"split_main": ["train"] * 8 + ["test"] * 4})
    cvact = write_locations(tmp_path / "cvact", 12, -35.2, 149.1,
                            {"split_val": ["train"] * 4 + ["val"] * 2 + ["test"] * 3 + [""] * 3,
                             "split_test": ["train"] * 4 + ["val"] * 2 + [""] * 3 + ["test"] * 3})
    roles = query_roles("cvact", pd.read_csv(cvact / "queries.csv", keep_default_na=False))
    assert roles.tolist() == (["train"] * 4 + ["val"] * 2 + ["test (CVACT-Val)"] * 3 + ["test (CVACT-Test)"] * 3)
    prepared = [f"vigor={tiny['vigor']}", f"cvusa={cvusa}", f"cvact={cvact}"]
    png, pdf = build_twice(tmp_path, "dataset_maps", config, prepared=prepared)
    check_outputs(png, pdf, (1200, 600))
    fig = draw_dataset_maps(parse_prepared(prepared))
    titles = [ax.get_title() for ax in fig.axes]
    assert [t.split("\n")[0] for t in titles] == [
        "VIGOR Chicago (cross-area: test)", "VIGOR Seattle (cross-area: train)",
        "CVUSA: 12 aerials, 12 panoramas", "CVACT: 12 aerials, 12 panoramas"]
    assert titles[0].endswith("9 aerials, 3 panoramas")
    with pytest.raises(DataError, match="unknown dataset"):
        draw_dataset_maps({"kitti": cvusa})


def test_cli_figure_command(tmp_path, tiny):
    out = tmp_path / "maps.png"
    assert main(["figure", "dataset_maps", "--prepared", f"vigor={tiny['vigor']}", "--out", str(out)]) == 0
    check_outputs(out, out.with_suffix(".pdf"))
    # A model figure without its model is reported as bad input (exit status 2), nothing written.
    assert main(["figure", "pose_maps", "--prepared", str(tiny["vigor"]), "--out", str(tmp_path / "p.png")]) == 2
    assert not (tmp_path / "p.png").exists()
    assert set(FIGURES) == {"summary_bars", "reranking_examples", "pose_maps", "bev_illustration", "dataset_maps",
                            "training_curves"}


# --------------------------------------------------------------------------------- training_curves
def write_log(root: Path, train: str, orientation: str, stage: str, variant: str, seed: int = 0,
              epochs: int = 4, validated: bool = True) -> Path:
    """A log.csv as the trainer writes it, at the workflow's path under `root`."""
    epoch = np.arange(1, epochs + 1)
    log = {"epoch": epoch, "loss": 5.0 / epoch, "lr": 1e-3, "in_batch_r1": 0.1 * epoch, "seconds": 1.0,
           "data_seconds": 0.1, "val_r1": 2.0 * epoch if validated else np.nan}
    if stage == "stage1":
        log["val_median_rank_pct"] = 50.0 - 10.0 * epoch if validated else np.nan
    if stage == "stage2":
        log["val_median_m"] = 15.0 - epoch if validated else np.nan
    path = root / train / orientation / stage / variant / f"seed{seed}" / "log.csv"
    write_csv(pd.DataFrame({**log, "val_seconds": 0.2}), path)
    return path


def test_training_curves(tmp_path, config):
    root = tmp_path / "results" / "models"
    logs = [write_log(root, "vigor-same", o, st, "default")
            for o in ("known", "unknown") for st in ("stage1", "stage2")]
    logs += [write_log(root, "vigor-same", "known", "stage2", "stride8"),
             write_log(root, "vigor-same", "known", "stage2", "default", seed=1),
             write_log(root, "cvact-val", "known", "stage1", "metric19", validated=False),
             write_log(root, "cvact-val", "known", "stage2", "default", epochs=1)]
    frame = read_training_logs(logs)
    assert len(frame) == 8 * 4 - 3
    one = frame[(frame["train"] == "vigor-same") & (frame["stage"] == "stage2") & (frame["variant"] == "stride8")]
    assert one["val_median_m"].tolist() == [14.0, 13.0, 12.0, 11.0] and set(one["seed"]) == {0}
    assert frame[frame["stage"] == "stage1"]["val_median_m"].isna().all()  # stage 1 logs no pose
    rank = frame[(frame["train"] == "vigor-same") & (frame["stage"] == "stage1") & (frame["orientation"] == "known")]
    assert rank["val_median_rank_pct"].tolist() == [40.0, 30.0, 20.0, 10.0]
    assert frame[frame["stage"] == "stage2"]["val_median_rank_pct"].isna().all()
    png, pdf = build_twice(tmp_path, "training_curves", config, logs=logs)
    check_outputs(png, pdf, (600, 600))
    fig = draw_training_curves(frame)
    # 6 rows (stage 1 loss, R@1 and median rank, stage 2 loss, R@1 and median error) x 2 settings in the
    # grid's order.
    assert len(fig.axes) == 12 and [ax.get_title() for ax in fig.axes[:2]] == ["vigor-same", "cvact-val"]
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[0] == "default, known orientation" and "stride8, known orientation" in labels
    assert "metric19, known orientation" in labels
    # cvact-val's stage-1 validation is not logged: its panel says so instead of drawing nothing.
    assert [t.get_text() for t in fig.axes[3].texts] == ["not logged"]
    assert [t.get_text() for t in fig.axes[5].texts] == ["not logged"]
    assert len(fig.axes[6].lines) == 4  # vigor-same stage-2 loss: 2 orientations, stride8, a second seed


def test_training_curves_bad_input(tmp_path, config):
    with pytest.raises(DataError, match="layout"):
        read_training_logs([tmp_path / "somewhere" / "log.csv"])
    with pytest.raises(DataError, match="not found"):
        read_training_logs([tmp_path / "vigor-same" / "known" / "stage1" / "default" / "seed0" / "log.csv"])
    bad = tmp_path / "vigor-same" / "known" / "stage2" / "default" / "seed0" / "log.csv"
    bad.parent.mkdir(parents=True)
    bad.write_text("epoch,lr\n1,0.1\n")
    with pytest.raises(DataError, match="lacks columns"):
        read_training_logs([bad])
    assert main(["figure", "training_curves", "--out", str(tmp_path / "t.png")]) == 2  # no --logs
    assert not (tmp_path / "t.png").exists()
    good = write_log(tmp_path, "vigor-same", "known", "stage1", "default")
    assert main(["figure", "training_curves", "--logs", str(good), "--out", str(tmp_path / "t.png")]) == 0
    check_outputs(tmp_path / "t.png", tmp_path / "t.pdf", (300, 300))


# ------------------------------------------------------------------------------ the model figures
def test_reranking_examples_match_brute_force(tmp_path, tiny, config):
    data = PreparedData.open(tiny["vigor"])
    r = rerank_examples(data, tiny["stage1_unknown"], tiny["stage2_unknown"], "same", "unknown", config, n=3)
    test_rows = np.flatnonzero(data.queries["split_same"].to_numpy() == "test")
    refs = np.arange(len(data.references))  # every aerial is in the test database
    headings = fixed_test_headings(len(test_rows), PANO_HW[1], int(config["seed"]))
    pos_in_test = np.searchsorted(test_rows, r.rows)
    assert np.isin(r.rows, test_rows).all() and len(set(r.rows)) == 3
    np.testing.assert_array_equal(r.headings, headings[pos_in_test])
    np.testing.assert_array_equal(r.positives, data.queries["pos"].to_numpy()[r.rows])

    # Stage 1 by brute force: all similarities, sorted.
    device = torch.device("cpu")
    m1 = load_model(tiny["stage1_unknown"], device)
    q = embed(m1, data.arrays["pano"], r.rows, device, headings=r.headings)
    a = embed(m1, data.arrays["aerial_stage1"], refs, device)
    sims = (q @ a.T).double()
    order = torch.argsort(sims, dim=1, descending=True, stable=True)
    np.testing.assert_array_equal(r.candidates, refs[order.numpy()])
    ranks = (sims > sims.gather(1, torch.as_tensor(r.positives)[:, None])).sum(1)
    np.testing.assert_array_equal(r.stage1_ranks, ranks.numpy())
    # The pool puts queries with their positive in the top 5 first (all of them are, with 18 aerials
    # and a random model, only by chance: so check the order, not the count).
    top5 = r.stage1_ranks < 5
    assert not (np.diff(top5.astype(int)) > 0).any()

    # Stage 2 by the all-pairs scorer of the model, then Bayes with the stage-1 prior.
    m2 = load_model(tiny["stage2_unknown"], device)
    f_a, _ = bev_maps(m2, data.arrays["aerial_stage2"], refs, device)
    f_b, mask = bev_maps(m2, data.arrays["pano"], r.rows, device, headings=r.headings)
    with torch.no_grad():
        s = m2.pair_scores(f_a, f_b, mask.expand(len(r.rows), -1, -1, -1)).double()
    prior = torch.log_softmax(sims.gather(1, order) / prior_temperature(config, tiny["stage1_unknown"]), dim=1)
    expected = s.gather(1, order) + prior
    torch.testing.assert_close(torch.as_tensor(r.final), expected, rtol=1e-4, atol=1e-3)

    png, pdf = build_twice(tmp_path, "reranking_examples", config, prepared=[str(tiny["vigor"])],
                           stage1=tiny["stage1_unknown"], stage2=tiny["stage2_unknown"], orientation="unknown", n=2)
    check_outputs(png, pdf)


def test_pose_maps(tmp_path, tiny, config):
    data = PreparedData.open(tiny["vigor"])
    ex = pose_examples(data, tiny["stage2_unknown"], "same", "unknown", config, n=3)
    n_t = config["model"]["stage2"]["n_t"]["vigor"]
    assert ex.probability.shape == (3, n_t, n_t) and ex.n_theta == config["model"]["stage2"]["n_theta_unknown"]
    np.testing.assert_allclose(ex.probability.sum(axis=(1, 2)), 1.0, rtol=1e-6)
    # The expected position is a probability-weighted mean of the hypotheses: inside their span.
    for coord in (ex.pose.row, ex.pose.col):
        px = (coord.numpy() + 0.5) * ex.stride
        assert ((px >= ex.hypothesis_px[0] - 1e-6) & (px <= ex.hypothesis_px[-1] + 1e-6)).all()
    # Hypotheses sit one cell (stride pixels) apart, centred on the aerial.
    np.testing.assert_allclose(np.diff(ex.hypothesis_px), ex.stride)
    assert ex.hypothesis_px.mean() == pytest.approx(AERIAL_PX / 2)
    png, pdf = build_twice(tmp_path, "pose_maps", config, prepared=[str(tiny["vigor"])],
                           stage2=tiny["stage2_unknown"], orientation="unknown", n=3)
    check_outputs(png, pdf)


def test_bev_stages_are_the_projection(tiny, config):
    data = PreparedData.open(tiny["vigor"])
    model = load_model(tiny["stage2_known"], torch.device("cpu"))
    pano = np.asarray(data.arrays["pano"][0])
    s = bev_stages(model, pano, heading=90.0)
    with torch.no_grad():
        x = to_tensor(roll_heading(pano, 90.0))[None]
        f_bev, mask = model.bev(model.pano_encoder(x))
        f_norm, _ = model.encode_pano(x)
    torch.testing.assert_close(s.f_bev, f_bev[0])
    torch.testing.assert_close(s.mask, mask[0, 0])
    torch.testing.assert_close(model.normalize_bev(s.f_bev[None], s.mask[None, None])[0], f_norm[0])
    s2 = config["model"]["stage2"]
    c, d, w = s.polar.shape
    assert (d, w) == (s2["depth_bins"], PANO_HW[1] // s2["pano_stride"])
    torch.testing.assert_close(s.depth.sum(dim=1), torch.ones(d, w))  # softmax over each column's rows
    # Bin k of column u is the depth-weighted mean of that column of F_P.
    torch.testing.assert_close(s.polar, torch.einsum("kvu,cvu->cku", s.depth, s.f_p))


def test_bev_illustration(tmp_path, tiny, config):
    png, pdf = build_twice(tmp_path, "bev_illustration", config, prepared=[str(tiny["vigor"])],
                           stage2=tiny["stage2_known"], orientation="known")
    check_outputs(png, pdf)
    # PCA: orthonormal axes in decreasing variance, the sign fixed by the largest loading.
    x = torch.randn(200, 6, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * torch.arange(6, 0, -1)
    mean, basis, lo, hi = pca3(x)
    torch.testing.assert_close(basis.T @ basis, torch.eye(3, dtype=torch.float64))
    var = ((x - mean) @ basis).var(0)
    assert (var[:-1] >= var[1:]).all() and (lo < hi).all()
    assert (basis.gather(0, basis.abs().argmax(0, keepdim=True)) > 0).all()
    _, flipped, _, _ = pca3(-x)
    torch.testing.assert_close(flipped, basis)  # the colouring does not depend on the sign of the data


def test_model_figures_need_their_inputs(tmp_path, tiny, config):
    with pytest.raises(ConfigError, match="--stage1"):
        make_figure("reranking_examples", config, tmp_path / "r.png", prepared=[str(tiny["vigor"])],
                    stage2=tiny["stage2_unknown"])
    with pytest.raises(ConfigError, match="one prepared folder"):
        make_figure("pose_maps", config, tmp_path / "p.png", prepared=[f"a={tiny['vigor']}", f"b={tiny['vigor']}"],
                    stage2=tiny["stage2_unknown"])
    with pytest.raises(ValueError, match=".png"):
        make_figure("summary_bars", config, tmp_path / "s.svg")
    assert not list(tmp_path.iterdir())
