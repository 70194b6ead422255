"""`cbev localize`: a panorama and aerial image files -> camera latitude / longitude, heading, score.

Localising a held-out synthetic panorama from the dataset's own files must give the arrays `prepare` wrote,
the pose evaluation reads from them, and a latitude / longitude whose distance from the labelled camera is
that pose's error in metres (Web Mercator metres against the haversine's sphere: within 0.3 %)."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from PIL import Image

from cbev import geo
from cbev.config import load_config
from cbev.data.dataset import PreparedData, roll_heading
from cbev.errors import DataError
from cbev.inference import bev_maps, load_model
from cbev.localize import csv_aerials, load_panorama, localize, vigor_aerials
from cbev.models.matching import score_volume
from cbev.models.pose import expected_pose

from conftest import SMOKE_CONFIG


@pytest.fixture(scope="module")
def world(training_world, reference_run):
    """(prepared data, the raw dataset root, the known-orientation C-BEV model, the model's sizes)."""
    data = PreparedData.open(training_world.prepared)
    sizes = load_config([SMOKE_CONFIG])["prepare"]["sizes"]["vigor"]
    model = load_model(reference_run / "stage2" / "model.pt", torch.device("cpu"))
    return data, training_world.base / "synthetic" / "vigor", model, sizes


def _test_rows(data: PreparedData) -> np.ndarray:
    return np.flatnonzero(data.queries["split_same"].to_numpy() == "test")


def test_localising_files_reproduces_evaluation_and_labels(world):
    data, root, model, sizes = world
    rows = _test_rows(data)
    assert len(rows) >= 2
    for i in rows:
        q = data.queries.iloc[i]
        pos = int(q["pos"])
        pano = load_panorama(root / q["path"], tuple(sizes["pano_size"]))
        assert np.array_equal(pano, data.arrays["pano"][i])
        [found] = localize(model, pano, vigor_aerials([root / data.references["path"][pos]]), sizes, 0.0)
        assert np.array_equal(found.image, data.arrays["aerial_stage2"][pos])
        # references.csv keeps 12 digits
        assert found.m_per_px == pytest.approx(data.references["m_per_px_stage2"][pos], rel=1e-9)
        # the pose evaluation reads from the prepared arrays
        f_a, _ = bev_maps(model, data.arrays["aerial_stage2"], np.array([pos]), torch.device("cpu"))
        f_b, mask = bev_maps(model, data.arrays["pano"], np.array([i]), torch.device("cpu"), headings=np.zeros(1))
        with torch.no_grad():
            vol = score_volume(f_a, f_b, mask, model.n_theta, model.n_t).double() / model.temperature
        pose = expected_pose(vol, f_a.shape[-1], model.l_B)
        stride = data.arrays["aerial_stage2"].shape[1] / f_a.shape[-1]
        want = ((float(pose.row[0]) + 0.5) * stride, (float(pose.col[0]) + 0.5) * stride)
        assert found.camera_px == pytest.approx(want, abs=1e-4)
        error_px_m = np.hypot(want[0] - q["cam_row_stage2"], want[1] - q["cam_col_stage2"]) * found.m_per_px
        error_m = geo.haversine_m(q["lat"], q["lon"], found.lat, found.lon)
        assert error_m == pytest.approx(error_px_m, rel=3e-3, abs=0.01)
        assert found.probability == 1.0 and found.heading_deg == 0.0


def test_candidates_are_ranked_and_a_given_heading_turns_the_panorama(world):
    data, root, model, sizes = world
    i = int(_test_rows(data)[0])
    q = data.queries.iloc[i]
    aerials = vigor_aerials([root / p for p in data.references["path"][:5]])
    pano = load_panorama(root / q["path"], tuple(sizes["pano_size"]))
    north = localize(model, pano, aerials, sizes, 0.0)
    assert [r.score for r in north] == sorted((r.score for r in north), reverse=True)
    assert sum(r.probability for r in north) == pytest.approx(1.0)
    # the same camera turned 90 degrees, with its heading given: the same poses
    heading = 90.0
    turned = localize(model, roll_heading(pano, heading), aerials, sizes, heading)
    assert [r.aerial for r in turned] == [r.aerial for r in north]
    for a, b in zip(turned, north):
        assert (a.lat, a.lon, a.score) == pytest.approx((b.lat, b.lon, b.score), abs=1e-9)
        assert a.heading_deg == heading


def test_the_pose_readout_temperature_moves_the_pose_but_not_the_scores(world):
    """eval.pose_temperature only changes which softmax the pose is the mean of: a colder one gives the pose of
    expected_pose at that temperature (a hot one pulls it towards the centre of the hypothesis grid)."""
    data, root, model, sizes = world
    i = int(_test_rows(data)[1])
    q = data.queries.iloc[i]
    pos = int(q["pos"])
    pano = load_panorama(root / q["path"], tuple(sizes["pano_size"]))
    aerials = vigor_aerials([root / data.references["path"][pos]])
    default = localize(model, pano, aerials, sizes, 0.0)[0]
    f_a, _ = bev_maps(model, data.arrays["aerial_stage2"], np.array([pos]), torch.device("cpu"))
    f_b, mask = bev_maps(model, data.arrays["pano"], np.array([i]), torch.device("cpu"), headings=np.zeros(1))
    with torch.no_grad():
        raw = score_volume(f_a, f_b, mask, model.n_theta, model.n_t).double()
    stride = data.arrays["aerial_stage2"].shape[1] / f_a.shape[-1]
    centre = (expected_pose(torch.zeros_like(raw), f_a.shape[-1], model.l_B).row.item() + 0.5) * stride
    for t in (model.temperature / 4, model.temperature * 100):
        found = localize(model, pano, aerials, sizes, 0.0, pose_temperature=t)[0]
        pose = expected_pose(raw / t, f_a.shape[-1], model.l_B)
        want = ((pose.row.item() + 0.5) * stride, (pose.col.item() + 0.5) * stride)
        assert found.camera_px == pytest.approx(want, abs=1e-6)
        assert (found.score, found.probability) == (default.score, default.probability)
    hot = localize(model, pano, aerials, sizes, 0.0, pose_temperature=1e6)[0]
    assert hot.camera_px == pytest.approx((centre, centre), abs=1e-3)


def test_known_orientation_model_needs_a_heading(world):
    data, root, model, sizes = world
    q = data.queries.iloc[int(_test_rows(data)[0])]
    pano = load_panorama(root / q["path"], tuple(sizes["pano_size"]))
    with pytest.raises(DataError, match="heading") as err:
        localize(model, pano, vigor_aerials([root / data.references["path"][0]]), sizes, None)
    assert err.value.key == "heading"


def test_bad_images_and_lists_name_the_file(world, tmp_path):
    data, root, model, sizes = world
    Image.new("RGB", (40, 30)).save(tmp_path / "satellite_41.88_-87.63.png")
    with pytest.raises(DataError, match="aerial is 40 x 30 px") as err:
        localize(model, data.arrays["pano"][0], vigor_aerials([tmp_path / "satellite_41.88_-87.63.png"]), sizes, 0.0)
    assert "satellite_41.88_-87.63.png" in str(err.value)
    (tmp_path / "satellite_1.0_2.0.png").write_text("not an image")
    with pytest.raises(DataError, match="not an image"):
        localize(model, data.arrays["pano"][0], vigor_aerials([tmp_path / "satellite_1.0_2.0.png"]), sizes, 0.0)
    Image.new("RGB", (64, 64)).save(tmp_path / "square_pano.jpg")
    with pytest.raises(DataError, match="twice as wide"):
        load_panorama(tmp_path / "square_pano.jpg", tuple(sizes["pano_size"]))
    with pytest.raises(DataError, match="aerial image not found"):
        vigor_aerials([tmp_path / "satellite_3.0_4.0.png"])
    listing = tmp_path / "aerials.csv"
    listing.write_text("path,lat,lon\nx.png,1,2\n")
    with pytest.raises(DataError, match="lacks column side_m") as err:
        csv_aerials(listing)
    assert err.value.line == 1
    listing.write_text("path,lat,lon,side_m\nsatellite_41.88_-87.63.png,41.88,-87.63,wide\n")
    with pytest.raises(DataError, match="must be numbers") as err:
        csv_aerials(listing)
    assert err.value.line == 2


def test_command_line_writes_poses_and_picture(world, training_world, reference_run, run_cbev, tmp_path):
    data, root, _, _ = world
    i = int(_test_rows(data)[0])
    q = data.queries.iloc[i]
    pos = int(q["pos"])
    names = [root / data.references["path"][j] for j in {pos, 0, 1}]
    listing = tmp_path / "aerials.csv"
    with open(listing, "w", newline="") as handle:
        out = csv.writer(handle)
        out.writerow(["path", "lat", "lon", "side_m"])
        for j in {pos, 0, 1}:
            ref = data.references.iloc[j]
            out.writerow([root / ref["path"], ref["lat"], ref["lon"], ref["side_m"]])
    common = ["--model", reference_run / "stage2" / "model.pt", "--pano", root / q["path"], "--heading", "0",
              "--config", SMOKE_CONFIG, "--config-json", json.dumps({"device": "cpu"})]
    by_name = run_cbev("localize", *common, "--aerial", *names, "--out-csv", tmp_path / "a.csv",
                       "--out-png", tmp_path / "a.png", cwd=tmp_path)
    assert by_name.returncode == 0, by_name.stderr
    by_list = run_cbev("localize", *common, "--aerial-csv", listing, "--out-csv", tmp_path / "b.csv", cwd=tmp_path)
    assert by_list.returncode == 0, by_list.stderr
    a, b = (list(csv.DictReader(open(tmp_path / f"{n}.csv"))) for n in "ab")
    assert len(a) == 3 and [r["aerial"] for r in a] == [r["aerial"] for r in b]
    assert [float(r["lat"]) for r in a] == pytest.approx([float(r["lat"]) for r in b], abs=1e-7)
    assert sum(float(r["probability"]) for r in a) == pytest.approx(1.0, abs=1e-6)
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / "a.pdf").is_file()
    stage1 = run_cbev("localize", *common[:1], reference_run / "stage1" / "model.pt", *common[2:], "--aerial",
                      names[0], cwd=tmp_path)
    assert stage1.returncode == 2 and "stage1 model cannot localise" in stage1.stderr
    assert "model.pt" in stage1.stderr
