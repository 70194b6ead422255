"""Loaders on tiny dataset trees: valid trees load with the right rows, bad input names file and line."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.io

from cbev import geo
from cbev.data import cvact, cvusa, vigor
from cbev.data.index import DatasetIndex, validate_index
from cbev.errors import DataError

# ---------------------------------------------------------------- VIGOR

CITY_CENTRES = {"Chicago": (41.88, -87.63), "NewYork": (40.75, -73.98),
                "SanFrancisco": (37.77, -122.42), "Seattle": (47.61, -122.33)}
# Camera pixel offsets from the positive aerial (inside its central quarter), one per panorama.
CAMERAS = [(37.25, -55.5), (-120.0, 10.75), (0.0, 0.0), (150.5, 149.0), (-80.0, -159.0)]
SAME_TRAIN, SAME_TEST = (0, 1), (2, 3)  # panorama 4 is in no same-area file


def aerial_grid(city: str) -> tuple[list[str], np.ndarray, np.ndarray]:
    """A 3 x 3 grid of aerial names spaced half a tile (320 px), row-major from north-west."""
    lat0, lon0 = CITY_CENTRES[city]
    rows, cols = np.meshgrid([-320.0, 0.0, 320.0], [-320.0, 0.0, 320.0], indexing="ij")
    lat, lon = geo.pixel_offset_to_latlon(lat0, lon0, rows.ravel(), cols.ravel(), 20)
    names = [f"satellite_{a:.10f}_{o:.10f}.png" for a, o in zip(lat, lon)]
    lat, lon = vigor.parse_aerial_names(names)  # exactly what a loader will read back
    return names, lat, lon


def label_lines(city: str) -> tuple[list[str], list[str]]:
    """Label lines of the city's panoramas (positive = centre aerial) and their positive names."""
    names, lat, lon = aerial_grid(city)
    lines, positives = [], []
    for k, (dr, dc) in enumerate(CAMERAS):
        plat, plon = geo.pixel_offset_to_latlon(lat[4], lon[4], dr, dc, 20)
        pano = f"pano{city[:3]}{k},{plat:.10f},{plon:.10f},.jpg"
        plat, plon = float(pano.split(",")[1]), float(pano.split(",")[2])
        sr, sc = (1 if dr >= 0 else -1), (1 if dc >= 0 else -1)  # neighbours on the camera's side
        block = [4, 4 + 3 * sr, 4 + sc, 4 + 3 * sr + sc]
        tokens = [pano]
        for a in block:
            drow, dcol = geo.latlon_to_pixel_offset(lat[a], lon[a], plat, plon, 20)
            tokens += [names[a], f"{drow:.6f}", f"{-dcol:.6f}"]  # d0 = drow, d1 = -dcol
        lines.append(" ".join(tokens))
        positives.append(names[4])
    return lines, positives


def make_vigor(root: Path, layout: str = "official", labels: str = "corrected") -> Path:
    split_dir, suffix = ("splits__corrected", "__corrected") if labels == "corrected" else ("splits", "")
    for city in vigor.CITIES:
        if layout == "official":
            (root / city / "panorama").mkdir(parents=True)
            (root / city / "satellite").mkdir(parents=True)
        else:
            (root / "ground" / city).mkdir(parents=True)
            (root / "satellite" / city).mkdir(parents=True)
        d = root / split_dir / city
        d.mkdir(parents=True)
        (d / "satellite_list.txt").write_text("\n".join(aerial_grid(city)[0]) + "\n")
        lines, _ = label_lines(city)
        (d / f"pano_label_balanced{suffix}.txt").write_text("\n".join(lines))  # no final newline, as VIGOR
        for stem, rows in (("same_area_balanced_train", SAME_TRAIN), ("same_area_balanced_test", SAME_TEST)):
            (d / f"{stem}{suffix}.txt").write_text("\n".join(lines[i] for i in rows) + "\n")
    return root


@pytest.mark.parametrize("layout", ["official", "sample4geo"])
@pytest.mark.parametrize("labels", ["corrected", "original"])
def test_vigor_loads(tmp_path: Path, layout: str, labels: str) -> None:
    root = make_vigor(tmp_path / "VIGOR", layout, labels)
    assert vigor.detect_layout(root) == layout
    index = vigor.load_vigor(root, labels=labels)
    validate_index(index)
    q, r = index.queries, index.references
    assert index.benchmarks == ("same", "cross") and index.skipped == 0
    assert len(r) == 9 * 4 and len(q) == len(CAMERAS) * 4
    assert list(q["city"].unique()) == list(vigor.CITIES) == list(r["city"].unique())
    # Camera pixels reproduce the chosen offsets: label -> row = 320 + d0, col = 320 - d1.
    expected = np.tile(np.array(CAMERAS), (4, 1)) + 320.0
    # Names carry 10 decimals of a degree (~1e-5 m), so the round trip holds to ~1e-4 px.
    np.testing.assert_allclose(q[["cam_row", "cam_col"]].to_numpy(), expected, atol=1e-3)
    for city in vigor.CITIES:
        qc = q[q["city"] == city]
        _, positives = label_lines(city)
        assert r["name"].to_numpy()[qc["pos"].to_numpy()].tolist() == positives
        assert (r["city"].to_numpy()[qc["pos"].to_numpy()] == city).all()
        cross = "train" if city in ("NewYork", "Seattle") else "test"
        assert (qc["split_cross"] == cross).all()
        assert qc["split_same"].tolist() == ["train", "train", "test", "test", ""]
    # Semi-positives: three distinct other aerials of the same city, their cameras inside the image.
    semi = np.array([s.split() for s in q["semi"]], dtype=int)
    assert semi.shape == (len(q), 3) and (semi != q["pos"].to_numpy()[:, None]).all()
    assert (r["city"].to_numpy()[semi] == q["city"].to_numpy()[:, None]).all()
    assert r["train_same"].all() and r["test_same"].all()
    assert (r["train_cross"] == r["city"].isin(["NewYork", "Seattle"])).all()
    assert (r["test_cross"] == r["city"].isin(["Chicago", "SanFrancisco"])).all()
    np.testing.assert_allclose(r["m_per_px"], geo.metres_per_pixel(r["lat"].to_numpy(), 20))
    np.testing.assert_allclose(r["side_m"], 640 * r["m_per_px"])
    assert (r["zoom"] == 20).all() and (r["native_px"] == 640).all()
    pano_dir, sat_dir = ("Chicago/panorama", "Chicago/satellite") if layout == "official" \
        else ("ground/Chicago", "satellite/Chicago")
    assert q["path"].iloc[0] == f"{pano_dir}/{q['name'].iloc[0]}"
    assert r["path"].iloc[0] == f"{sat_dir}/{r['name'].iloc[0]}"


def test_vigor_records_round_trip(tmp_path: Path) -> None:
    root = make_vigor(tmp_path)
    records = vigor.read_labels(root / "splits__corrected/Seattle/pano_label_balanced__corrected.txt")
    assert len(records) == len(CAMERAS)
    for rec, (dr, dc) in zip(records, CAMERAS):
        assert rec.panorama.endswith(",.jpg") and len(rec.aerials) == 4
        assert vigor.camera_pixel(rec.aerials[0].d0, rec.aerials[0].d1) == pytest.approx((320 + dr, 320 + dc),
                                                                                          abs=1e-3)
        drow, dcol = geo.latlon_to_pixel_offset(rec.aerials[0].lat, rec.aerials[0].lon, rec.lat, rec.lon, 20)
        assert (drow, dcol) == pytest.approx((dr, dc), abs=1e-3)


def _rewrite_line(path: Path, line: int, edit) -> None:
    lines = path.read_text().splitlines()
    lines[line - 1] = edit(lines[line - 1])
    path.write_text("\n".join(lines) + "\n")


LABEL_EDITS = {
    "12 tokens": lambda s: " ".join(s.split()[:12]),
    "14 tokens": lambda s: s + " 1.0",
    "bad latitude": lambda s: s.replace(",", ",4x", 1),
    "bad d0": lambda s: " ".join(t if i != 2 else "twelve" for i, t in enumerate(s.split())),
    "bad aerial name": lambda s: s.replace("satellite_", "sat_", 1),
    "bad panorama name": lambda s: s.replace(",.jpg", ".jpg", 1),
}


@pytest.mark.parametrize("edit", list(LABEL_EDITS))
def test_vigor_bad_label_line(tmp_path: Path, edit: str) -> None:
    root = make_vigor(tmp_path)
    path = root / "splits__corrected/NewYork/pano_label_balanced__corrected.txt"
    _rewrite_line(path, 3, LABEL_EDITS[edit])
    with pytest.raises(DataError) as exc:
        vigor.load_vigor(root)
    assert str(exc.value).startswith(f"{path}:3")
    with pytest.raises(DataError, match=re.escape(f"{path}:3")):
        vigor.read_labels(path)


def test_vigor_token_count_message(tmp_path: Path) -> None:
    root = make_vigor(tmp_path)
    path = root / "splits__corrected/Chicago/same_area_balanced_test__corrected.txt"
    _rewrite_line(path, 2, LABEL_EDITS["12 tokens"])
    with pytest.raises(DataError, match="expected 13 .* got 12") as exc:
        vigor.load_vigor(root)
    assert exc.value.path == str(path) and exc.value.line == 2


def test_vigor_aerial_not_listed(tmp_path: Path) -> None:
    root = make_vigor(tmp_path)
    sat = root / "splits__corrected/Seattle/satellite_list.txt"
    names = sat.read_text().split()
    sat.write_text("\n".join(n for n in names if n != names[4]) + "\n")  # drop the positives' aerial
    with pytest.raises(DataError, match="not in") as exc:
        vigor.load_vigor(root)
    labels = root / "splits__corrected/Seattle/pano_label_balanced__corrected.txt"
    assert str(exc.value).startswith(f"{labels}:1")
    assert names[4] in str(exc.value)


def test_vigor_same_area_panorama_unknown(tmp_path: Path) -> None:
    root = make_vigor(tmp_path)
    cross = root / "splits__corrected/Chicago/pano_label_balanced__corrected.txt"
    lines = cross.read_text().splitlines()
    cross.write_text("\n".join(lines[1:]))  # panorama 0 stays in same_area_balanced_train only
    with pytest.raises(DataError) as exc:
        vigor.load_vigor(root)
    same = root / "splits__corrected/Chicago/same_area_balanced_train__corrected.txt"
    assert str(exc.value).startswith(f"{same}:1")


def test_vigor_missing_root_and_files(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=re.escape(str(tmp_path / "nope"))):
        vigor.load_vigor(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match=re.escape(str(tmp_path / "empty"))):
        vigor.detect_layout(tmp_path / "empty")
    root = make_vigor(tmp_path / "VIGOR")
    with pytest.raises(DataError, match=re.escape(str(root / "splits/Chicago/satellite_list.txt"))):
        vigor.load_vigor(root, labels="original")  # only the corrected labels exist
    missing = root / "splits__corrected/SanFrancisco/same_area_balanced_test__corrected.txt"
    missing.unlink()
    with pytest.raises(DataError, match=re.escape(str(missing)) + ": .*not found"):
        vigor.load_vigor(root)


def test_vigor_satellite_list_falls_back_to_original_splits(tmp_path: Path) -> None:
    root = make_vigor(tmp_path)
    for city in vigor.CITIES:  # SliceMatch's corrected folder may lack the lists
        (root / "splits" / city).mkdir(parents=True)
        (root / "splits__corrected" / city / "satellite_list.txt").rename(
            root / "splits" / city / "satellite_list.txt")
    assert len(vigor.load_vigor(root).references) == 36


def test_side_lengths() -> None:
    names = ["satellite_0.0_10.0.png", "satellite_60.0_-3.5.png"]
    np.testing.assert_allclose(vigor.side_lengths_m(names), 640 * 156543.03392 / 2**20 * np.array([1.0, 0.5]))


# ---------------------------------------------------------------- CVUSA

GPS = np.array([[30.0 + k, -100.0 - k, 30.0 + k + 1e-5, -100.0 - k - 1e-5] for k in range(6)])


def make_cvusa(root: Path, train_ids=(1, 2, 4), test_ids=(3, 5)) -> Path:
    (root / "splits").mkdir(parents=True)
    (root / "split_locations").mkdir()
    pd.DataFrame(np.c_[GPS, np.zeros(len(GPS))]).to_csv(root / "split_locations/all.csv", header=False,
                                                         index=False)
    for name, ids in (("train-19zl.csv", train_ids), ("val-19zl.csv", test_ids)):
        (root / "splits" / name).write_text("".join(
            f"bingmap/19/{i:07d}.jpg,streetview/panos/{i:07d}.jpg,streetview/annotations/{i:07d}.png\n"
            for i in ids))
    return root


def test_cvusa_loads(tmp_path: Path) -> None:
    index = cvusa.load_cvusa(make_cvusa(tmp_path))
    validate_index(index)
    q, r = index.queries, index.references
    assert index.benchmarks == ("main",) and len(q) == len(r) == 5
    assert q["split_main"].tolist() == ["train", "train", "train", "test", "test"]
    assert r["train_main"].tolist() == [True] * 3 + [False] * 2
    assert r["test_main"].tolist() == [False] * 3 + [True] * 2
    ids = np.array([1, 2, 4, 3, 5])
    np.testing.assert_array_equal(r[["lat", "lon"]].to_numpy(), GPS[ids - 1, :2])
    np.testing.assert_array_equal(q[["lat", "lon"]].to_numpy(), GPS[ids - 1, 2:])
    assert r["path"].iloc[2] == "bingmap/19/0000004.jpg"
    assert q["path"].iloc[2] == "streetview/panos/0000004.jpg"
    assert (q["pos"] == np.arange(5)).all() and (q["semi"] == "").all()
    assert (q["cam_row"] == 375).all() and (q["cam_col"] == 375).all()
    np.testing.assert_allclose(r["m_per_px"], geo.metres_per_pixel(GPS[ids - 1, 0], 19))
    assert (r["native_px"] == 750).all() and (r["zoom"] == 19).all()


def test_cvusa_two_columns(tmp_path: Path) -> None:
    root = make_cvusa(tmp_path)
    path = root / "splits/val-19zl.csv"
    _rewrite_line(path, 2, lambda s: ",".join(s.split(",")[:2]))
    with pytest.raises(DataError, match="expected 3 .* got 2") as exc:
        cvusa.load_cvusa(root)
    assert str(exc.value).startswith(f"{path}:2")


def test_cvusa_id_out_of_range(tmp_path: Path) -> None:
    root = make_cvusa(tmp_path, test_ids=(3, 7))
    with pytest.raises(DataError, match="outside 1..6") as exc:
        cvusa.load_cvusa(root)
    assert str(exc.value).startswith(f"{root / 'splits/val-19zl.csv'}:2")


def test_cvusa_missing_files(tmp_path: Path) -> None:
    root = make_cvusa(tmp_path)
    (root / "splits/train-19zl.csv").unlink()
    with pytest.raises(DataError, match=re.escape(str(root / "splits/train-19zl.csv"))):
        cvusa.load_cvusa(root)
    (root / "split_locations/all.csv").unlink()
    with pytest.raises(DataError, match=re.escape(str(root / "split_locations/all.csv"))):
        cvusa.load_cvusa(root)
    with pytest.raises(DataError, match=re.escape(str(tmp_path / "nope"))):
        cvusa.load_cvusa(tmp_path / "nope")


def test_cvusa_bad_gps_row(tmp_path: Path) -> None:
    root = make_cvusa(tmp_path)
    path = root / "split_locations/all.csv"
    _rewrite_line(path, 4, lambda s: "north," + s.split(",", 1)[1])
    with pytest.raises(DataError) as exc:
        cvusa.load_cvusa(root)
    assert str(exc.value).startswith(f"{path}:4")


# ---------------------------------------------------------------- CVACT

ACT_LATLON = np.array([[-35.28 - 0.01 * k, 149.13 + 0.01 * k] for k in range(7)])
ACT_IDS = [f"id{k:02d}_{'x' * k}" for k in range(7)]  # ids of different lengths: a padded char matrix


def make_cvact(root: Path, cell_ids: bool = False, northing_first: bool = False,
               drop: dict | None = None) -> Path:
    e, n = geo.latlon_to_utm(ACT_LATLON[:, 0], ACT_LATLON[:, 1], 55, True)
    utm = np.c_[n, e] if northing_first else np.c_[e, n]
    mat = {
        "panoIds": np.array(ACT_IDS, dtype=object) if cell_ids else ACT_IDS,
        "utm": utm,
        "trainSet": {"trainInd": np.array([[1], [2], [3]], dtype=float)},
        "valSet": {"valInd": np.array([[4], [5]], dtype=float)},
        "valSetAll": {"valInd": np.array([[4], [5], [6], [7]], dtype=float)},
    }
    for key, value in (drop or {}).items():
        if value is None:
            del mat[key]
        else:
            mat[key] = value
    root.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(root / "ACT_data.mat", mat)
    for folder, ks in (("ANU_data_small", range(5)), ("ANU_data_test", range(3, 7))):
        for sub in ("streetview", "satview_polish"):
            (root / folder / sub).mkdir(parents=True)
        for k in ks:
            (root / folder / "streetview" / cvact.pano_name(ACT_IDS[k])).touch()
            if (folder, k) != ("ANU_data_test", 5):  # one test aerial is missing
                (root / folder / "satview_polish" / cvact.aerial_name(ACT_IDS[k])).touch()
    (root / "ANU_data_small/streetview" / cvact.pano_name(ACT_IDS[1])).unlink()  # one train pano missing
    return root


@pytest.mark.parametrize("cell_ids,northing_first", [(False, False), (True, False), (False, True)])
def test_cvact_loads(tmp_path: Path, cell_ids: bool, northing_first: bool) -> None:
    index = cvact.load_cvact(make_cvact(tmp_path, cell_ids, northing_first))
    validate_index(index)
    q, r = index.queries, index.references
    assert index.benchmarks == ("val", "test")
    assert index.skipped == 2  # train id 1 (no panorama) and test id 5 (no aerial)
    kept = [0, 2, 3, 4, 3, 4, 6]  # train 0, 2; val 3, 4; test 3, 4, 6 (ids 3, 4 appear twice)
    assert q["name"].tolist() == [cvact.pano_name(ACT_IDS[k]) for k in kept]
    assert r["name"].tolist() == [cvact.aerial_name(ACT_IDS[k]) for k in kept]
    assert q["split_val"].tolist() == ["train", "train", "test", "test", "", "", ""]
    assert q["split_test"].tolist() == ["train", "train", "", "", "test", "test", "test"]
    assert r["train_val"].tolist() == r["train_test"].tolist() == [True] * 2 + [False] * 5
    assert r["test_val"].tolist() == [False] * 2 + [True] * 2 + [False] * 3
    assert r["test_test"].tolist() == [False] * 4 + [True] * 3
    assert q["path"].iloc[2] == f"ANU_data_small/streetview/{ACT_IDS[3]}_grdView.jpg"
    assert q["path"].iloc[4] == f"ANU_data_test/streetview/{ACT_IDS[3]}_grdView.jpg"
    assert r["path"].iloc[6] == f"ANU_data_test/satview_polish/{ACT_IDS[6]}_satView_polish.jpg"
    np.testing.assert_allclose(q[["lat", "lon"]].to_numpy(), ACT_LATLON[kept], atol=1e-10)
    np.testing.assert_allclose(r[["lat", "lon"]].to_numpy(), ACT_LATLON[kept], atol=1e-10)
    assert (q["cam_row"] == 600).all() and (q["cam_col"] == 600).all() and (q["pos"] == np.arange(7)).all()
    np.testing.assert_allclose(r["m_per_px"], geo.metres_per_pixel(ACT_LATLON[kept, 0], 21))
    assert (r["native_px"] == 1200).all() and (r["zoom"] == 21).all()


def test_cvact_missing_val_set_all(tmp_path: Path) -> None:
    root = make_cvact(tmp_path, drop={"valSetAll": None})
    with pytest.raises(DataError) as exc:
        cvact.load_cvact(root)
    assert str(exc.value).startswith(f"{root / 'ACT_data.mat'} [valSetAll]")


def test_cvact_missing_field(tmp_path: Path) -> None:
    root = make_cvact(tmp_path, drop={"valSet": {"valIndex": np.array([[4]])}})
    with pytest.raises(DataError, match=r"\[valSet.valInd\]"):
        cvact.load_cvact(root)


@pytest.mark.parametrize("bad", [0, 8])
def test_cvact_index_out_of_range(tmp_path: Path, bad: int) -> None:
    root = make_cvact(tmp_path, drop={"valSet": {"valInd": np.array([[4], [bad]], dtype=float)}})
    with pytest.raises(DataError, match="outside 1..7") as exc:
        cvact.load_cvact(root)
    assert str(exc.value).startswith(f"{root / 'ACT_data.mat'} [valSet.valInd]")


def test_cvact_plain_index_keys(tmp_path: Path) -> None:
    # An index stored as a plain array instead of a struct is read the same way.
    root = make_cvact(tmp_path, drop={"trainSet": np.array([[1], [2], [3]])})
    assert cvact.load_cvact(root).queries["split_val"].tolist()[:2] == ["train", "train"]


def test_cvact_missing_files(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=re.escape(str(tmp_path / "ACT_data.mat"))):
        cvact.load_cvact(tmp_path)
    root = make_cvact(tmp_path / "act", drop={"utm": None})
    with pytest.raises(DataError, match=r"\[utm\]"):
        cvact.load_cvact(root)


# ---------------------------------------------------------------- validate_index

def test_validate_index_rejects_bad_rows(tmp_path: Path) -> None:
    index = cvusa.load_cvusa(make_cvusa(tmp_path))
    bad = DatasetIndex(index.name, index.root, index.benchmarks,
                       index.queries.assign(pos=index.queries["pos"] + 1), index.references)
    with pytest.raises(DataError, match=r"\[queries.pos\]"):
        validate_index(bad)
    bad = DatasetIndex(index.name, index.root, index.benchmarks, index.queries.assign(semi="0 9"),
                       index.references)
    with pytest.raises(DataError, match=r"\[queries.semi\]"):
        validate_index(bad)
    bad = DatasetIndex(index.name, index.root, index.benchmarks, index.queries,
                       index.references.drop(columns=["test_main"]))
    with pytest.raises(DataError, match=r"\[references.test_main\]"):
        validate_index(bad)
    bad = DatasetIndex(index.name, index.root, index.benchmarks, index.queries.assign(split_main="val"),
                       index.references)
    with pytest.raises(DataError, match=r"\[queries.split_main\]"):
        validate_index(bad)
