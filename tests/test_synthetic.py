"""The synthetic world: determinism, real formats, geometry of both views, round trip through the loaders."""
from __future__ import annotations

import copy
import math
import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from PIL import Image

from cbev import geo
from cbev.data.synthetic import DEFAULTS, generate_all, write_cvusa, write_sample_figure, write_vigor
from cbev.data.synthetic import aerial, colour, panorama
from cbev.data.synthetic.city import camera_cells
from cbev.data.synthetic.cvact_writer import cvact_suburb
from cbev.data.synthetic.cvusa_writer import cvusa_town
from cbev.data.synthetic.styles import VIGOR_STYLES
from cbev.data.synthetic.vigor_writer import CITIES, ORIGINAL_M_PER_PX, PX_PER_CELL, TILE_CELLS, vigor_city
from cbev.data.synthetic.world import BUILDING, CAR, ROAD, STREET_KINDS, World, generate_world
from cbev.errors import ConfigError

# Small enough for seconds, big enough for every code path (interior tiles, two towns, all CVACT splits).
MICRO = {
    "seed": 0,
    "vigor": {"tiles_per_side": 4, "panos_per_region": 2, "aerial_px": 128, "pano_size": [32, 64]},
    "cvusa": {"n_train": 12, "n_test": 6, "aerial_px": 48, "pano_size": [16, 88]},
    "cvact": {"n_train": 10, "n_val": 4, "n_test": 6, "aerial_px": 40, "pano_size": [32, 64]},
}
PANO_RE = re.compile(r"^[A-Za-z0-9_-]{22},(-?\d+\.\d+),(-?\d+\.\d+),\.jpg$")
SAT_RE = re.compile(r"^satellite_(-?\d+\.\d+)_(-?\d+\.\d+)\.png$")


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synthetic_a")
    generate_all(out, MICRO, 0)
    return out


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_bytes(written, tmp_path):
    generate_all(tmp_path, MICRO, 0)
    a, b = _files(written), _files(tmp_path)
    assert sorted(a) == sorted(b)
    different = [k for k in a if a[k] != b[k]]
    assert different == []
    for key in ("vigor/splits__corrected/Seattle/pano_label_balanced__corrected.txt",
                "cvusa/split_locations/all.csv", "cvact/ACT_data.mat"):
        assert key in a  # every writer contributed, including its binary and text indexes


def test_other_seed_gives_other_data(written, tmp_path):
    write_cvusa(tmp_path, MICRO, 1)
    old = (written / "cvusa" / "split_locations" / "all.csv").read_text()
    assert (tmp_path / "cvusa" / "split_locations" / "all.csv").read_text() != old


def _label_lines(root: Path, city: str, corrected: bool,
                 stem: str = "pano_label_balanced") -> list[list[str]]:
    folder, suffix = ("splits__corrected", "__corrected") if corrected else ("splits", "")
    text = (root / folder / city / f"{stem}{suffix}.txt").read_text()
    return [line.split(" ") for line in text.splitlines()]


def test_vigor_labels_follow_the_real_format_and_geometry(written):
    root = written / "vigor"
    for name, _, _ in CITIES:
        sats = (root / "splits__corrected" / name / "satellite_list.txt").read_text().splitlines()
        assert sats == (root / "splits" / name / "satellite_list.txt").read_text().splitlines()
        assert len(sats) == MICRO["vigor"]["tiles_per_side"] ** 2 == len(set(sats))
        assert all(SAT_RE.match(s) and (root / name / "satellite" / s).is_file() for s in sats)
        lines = _label_lines(root, name, corrected=True)
        original = _label_lines(root, name, corrected=False)
        assert lines and len(lines) == len(original)
        per_tile: dict[str, int] = {}
        for tokens, orig in zip(lines, original):
            assert len(tokens) == 13 and len(orig) == 13
            assert orig[:2] + orig[4::3] == tokens[:2] + tokens[4::3]  # same panorama and aerials
            m = PANO_RE.match(tokens[0])
            assert m and (root / name / "panorama" / tokens[0]).is_file()
            p_lat, p_lon = float(m.group(1)), float(m.group(2))
            d = np.array([[float(tokens[i + 1]), float(tokens[i + 2])] for i in range(1, 13, 3)])
            assert np.all(d == np.round(d))
            assert all(re.fullmatch(r"-?\d+\.0", t) for t in tokens[2::3] + tokens[3::3])
            for j, sat in enumerate(tokens[1::3]):
                assert sat in sats
                s_lat, s_lon = map(float, SAT_RE.match(sat).groups())
                # d0 = aerial minus panorama latitude in Mercator pixels, d1 likewise for longitude.
                drow, dcol = geo.latlon_to_pixel_offset(s_lat, s_lon, p_lat, p_lon, 20)
                assert d[j, 0] == pytest.approx(drow, abs=1e-6)
                assert d[j, 1] == pytest.approx(-dcol, abs=1e-6)
                scale = geo.metres_per_pixel(s_lat, 20) / ORIGINAL_M_PER_PX
                assert float(orig[3 * j + 2]) == round(d[j, 0] * scale)
                assert float(orig[3 * j + 3]) == round(d[j, 1] * scale)
            cheb = np.abs(d).max(axis=1)
            assert cheb[0] < 160                              # positive: camera in the central quarter
            assert np.all((cheb[1:] > 160) & (cheb[1:] < 320))  # semi-positives: inside, outside the quarter
            steps = (d[1:] - d[0]) / 320                      # the three neighbours toward the camera
            assert sorted(map(tuple, np.abs(steps))) == [(0, 1), (1, 0), (1, 1)]
            per_tile[tokens[1]] = per_tile.get(tokens[1], 0) + 1
        assert max(per_tile.values()) <= MICRO["vigor"]["panos_per_region"]
        train = _label_lines(root, name, True, "same_area_balanced_train")
        test = _label_lines(root, name, True, "same_area_balanced_test")
        names = {t[0] for t in lines}
        assert {t[0] for t in train} | {t[0] for t in test} == names
        assert not {t[0] for t in train} & {t[0] for t in test} and abs(len(train) - len(test)) <= 1
        assert all(t in lines for t in train + test)


def test_vigor_cameras_stand_on_streets_and_tiles_are_the_mosaic(written):
    root = written / "vigor"
    city, _ = vigor_city(0, MICRO["vigor"]["tiles_per_side"], 0)
    allowed = camera_cells(city)
    frame = city.frame
    tiles = {}
    for tokens in _label_lines(root, city.name, corrected=True):
        p_lat, p_lon = map(float, PANO_RE.match(tokens[0]).groups())
        sat = tokens[1]
        s_lat, s_lon = map(float, SAT_RE.match(sat).groups())
        tr, tc = frame.cells(s_lat, s_lon)
        assert tr == pytest.approx(round(tr), abs=1e-6) and tc == pytest.approx(round(tc), abs=1e-6)
        cam_r = round(tr) + float(tokens[2]) / PX_PER_CELL    # camera row = 320 + d0 in the 640 px frame
        cam_c = round(tc) - float(tokens[3]) / PX_PER_CELL    # camera col = 320 - d1
        assert tuple(map(float, frame.cells(p_lat, p_lon))) == pytest.approx((cam_r, cam_c), abs=1e-6)
        cell = (int(math.floor(cam_r)), int(math.floor(cam_c)))
        assert city.ground_world.kind[cell] in STREET_KINDS and allowed[cell]
        tiles[sat] = (round(tr), round(tc))
    mosaic = np.asarray(city.mosaic)
    half = TILE_CELLS // 2
    for sat, (tr, tc) in tiles.items():  # aerial_px = 128 = cells per tile: the stored tile is the mosaic
        stored = np.asarray(Image.open(root / city.name / "satellite" / sat))
        assert np.array_equal(stored, mosaic[tr - half:tr + half, tc - half:tc + half])


def test_views_differ_as_real_ones_do():
    world = generate_world(VIGOR_STYLES["Seattle"], 300, 0.5, 7)
    a, g = world.view("aerial"), world.view("ground")
    assert np.any((a.kind == CAR) != (g.kind == CAR))         # parked cars of two different times
    _, albedo = aerial.top_surface(a)
    covered = np.isin(a.kind, STREET_KINDS) & (a.canopy_top > a.height)
    assert covered.any()                                       # trees hide streets from above
    assert np.array_equal(albedo[covered], a.canopy_rgb[covered])
    b = world.kind == BUILDING                                 # facades drawn apart from roofs
    assert not np.allclose(world.side_rgb[b], world.top_rgb[b])


def test_train_and_test_cities_have_different_styles():
    def palette_fits(rgb: np.ndarray, palette) -> np.ndarray:
        pal = np.asarray(palette)
        ratio = rgb[:, None, :] / pal[None, :, :]
        return np.any(np.all((ratio > 0.879) & (ratio < 1.121), axis=2), axis=1)

    for train in ("NewYork", "Seattle"):
        for test in ("Chicago", "SanFrancisco"):
            a, b = VIGOR_STYLES[train], VIGOR_STYLES[test]
            assert a.block_u_m != b.block_u_m and a.block_v_m != b.block_v_m
            assert a.height_median_m != b.height_median_m and a.lot_m != b.lot_m
            assert not set(a.facade_palette) & set(b.facade_palette)
            assert not set(a.roof_palette) & set(b.roof_palette)
    for name in ("NewYork", "Chicago"):
        style = VIGOR_STYLES[name]
        w = generate_world(style, 240, 0.5, 3)
        lots = np.unique(w.lot[w.lot >= 0])
        rgb = np.array([w.side_rgb[w.lot == k][0] for k in lots])
        assert palette_fits(rgb, style.facade_palette).all()   # the style's palette drives the facades
        other = VIGOR_STYLES["Chicago" if name == "NewYork" else "NewYork"]
        assert not palette_fits(rgb, other.facade_palette).all()
        base = w.height[w.kind == BUILDING]
        assert base.min() >= style.height_range_m[0]


def test_image_sizes_and_modes(written):
    h, w = MICRO["vigor"]["pano_size"]
    checks = [("vigor/*/satellite/*.png", (128, 128)), ("vigor/*/panorama/*.jpg", (w, h)),
              ("cvusa/bingmap/19/*.jpg", (48, 48)), ("cvusa/streetview/panos/*.jpg", (88, 16)),
              ("cvact/ANU_data_*/satview_polish/*.jpg", (40, 40)),
              ("cvact/ANU_data_*/streetview/*.jpg", (64, 32))]
    for pattern, size in checks:
        paths = sorted(written.glob(pattern))
        assert paths, pattern
        for p in paths:
            with Image.open(p) as im:
                assert im.size == size and im.mode == "RGB", p


def _blank_world(n: int = 200, cell_m: float = 0.5) -> World:
    z = np.zeros((n, n), np.float32)
    return World(style="test", cell_m=cell_m, kind=np.full((n, n), ROAD, np.uint8), height=z.copy(),
                 top_rgb=np.full((n, n, 3), 0.3, np.float32), side_rgb=np.full((n, n, 3), 0.6, np.float32),
                 lot=np.full((n, n), -1, np.int32), win_spacing=np.ones(1, np.float32),
                 win_rgb=np.zeros((1, 3), np.float32), win_shop=np.zeros(1, bool), floor_m=3.0,
                 canopy_bot=z.copy(), canopy_top=z.copy(), canopy_rgb=np.zeros((n, n, 3), np.float32),
                 outside_rgb=(0.3, 0.3, 0.3))


CLEAR_SKY = panorama.SkyLook((0.2, 0.4, 0.8), (0.7, 0.8, 0.9), 0.0, 1e12)


def _column(spec: panorama.PanoramaSpec, azimuth_deg: float) -> int:
    return int(np.argmin(np.abs((spec.azimuths_deg() - azimuth_deg + 180) % 360 - 180)))


def test_panorama_sees_a_facade_toward_the_building_and_sky_elsewhere():
    w = _blank_world()
    w.height[:, 111:] = 20.0                      # a 20 m wall 5.25 m east of the camera
    w.kind[:, 111:] = BUILDING
    w.top_rgb[99:102, 99:102] = (0.9, 0.1, 0.1)   # the cell under the camera, marked
    spec = panorama.PanoramaSpec.full(64, 128)
    rgb, what, depth = panorama.render(w, 100.5, 100.5, spec, CLEAR_SKY, np.random.default_rng(0))
    el = spec.elevations_deg()
    east, west = _column(spec, 90), _column(spec, -90)
    # The wall's top is seen at atan(17.5 / 5.25) = 73.3 deg; its foot at -atan(2.5 / 5.25) = -25.5 deg.
    assert np.all(what[(el > -24) & (el < 72), east] == panorama.SIDE)
    assert np.all(what[el > 74.5, east] == panorama.SKY)
    assert np.all(what[el < -27, east] == panorama.TOP)
    side = (el > -24) & (el < 72)
    longest = 5.25 / math.cos(math.radians(1.5)) + 0.25  # the column is 1.4 deg off east; one sample step
    assert np.all((depth[side, east] >= 5.25) & (depth[side, east] <= longest))
    assert np.all(what[el > 0, west] == panorama.SKY)
    assert np.all(what[el < -3, west] == panorama.TOP)
    assert np.allclose(rgb[-1], (0.9, 0.1, 0.1), atol=1e-5)  # straight down: the ground under the camera


def test_panorama_sees_under_tree_canopies():
    w = _blank_world()
    w.canopy_bot[75:80, 98:104], w.canopy_top[75:80, 98:104] = 4.0, 9.0  # 10.25 to 12.75 m north
    w.canopy_rgb[75:80, 98:104] = (0.1, 0.5, 0.1)
    spec = panorama.PanoramaSpec.full(128, 256)
    _, what, _ = panorama.render(w, 100.5, 100.5, spec, CLEAR_SKY, np.random.default_rng(0))
    el = spec.elevations_deg()
    north = _column(spec, 0)
    # Bottom face from atan(1.5 / 12.75) = 6.7 deg, front face up to atan(6.5 / 10.25) = 32.4 deg.
    assert np.all(what[(el > 8) & (el < 31), north] == panorama.CANOPY)
    assert np.all(what[(el > 0.5) & (el < 5.5), north] == panorama.SKY)   # under the canopy
    assert np.all(what[el > 34, north] == panorama.SKY)
    assert np.all(what[el < -3, north] == panorama.TOP)


def _brute_force(world: World, cam_r: float, cam_c: float, spec, cam_h: float = panorama.CAMERA_HEIGHT_M):
    """What each pixel shows, marching every ray sample by sample (the definition the renderer vectorises)."""
    rk64 = panorama.ray_distances(world.cell_m)
    rk, steps = rk64.astype(np.float32), (rk64 / world.cell_m).astype(np.float32)
    tangent = np.clip(np.tan(np.radians(spec.elevations_deg())), -999.0, 999.0)
    n = world.n
    what = np.zeros((spec.height, spec.width), np.uint8)
    dist = np.full((spec.height, spec.width), np.inf)
    for u, az in enumerate(np.radians(spec.azimuths_deg())):
        d_row, d_col = np.float32(-np.cos(az)), np.float32(np.sin(az))
        for v, t in enumerate(tangent):
            for k in range(rk.size):
                r = int(np.floor(np.float32(cam_r) + d_row * steps[k]))
                c = int(np.floor(np.float32(cam_c) + d_col * steps[k]))
                inside = 0 <= r < n and 0 <= c < n
                h = world.height[r, c] if inside else np.float32(0)
                top, bot = (world.canopy_top[r, c], world.canopy_bot[r, c]) if inside else (0, 0)
                if top > 0 and (bot - np.float32(cam_h)) / rk[k] <= t <= (top - np.float32(cam_h)) / rk[k]:
                    what[v, u], dist[v, u] = panorama.CANOPY, rk[k]
                    break
                if float((h - np.float32(cam_h)) / rk[k]) >= t:
                    prev = rk[k - 1] if k else 0.0
                    what[v, u] = panorama.TOP if cam_h + prev * np.float32(t) >= h else panorama.SIDE
                    dist[v, u] = rk[k]
                    break
            else:
                what[v, u] = panorama.FAR if t < 0 else panorama.SKY
    return what, dist


def test_vectorised_ray_caster_matches_a_per_pixel_march():
    rng = np.random.default_rng(5)
    w = _blank_world(120)
    for _ in range(25):  # random boxes and canopies around the camera
        r, c, s = rng.integers(0, 110), rng.integers(0, 110), rng.integers(2, 10)
        if not (r - 2 <= 60 < r + s + 2 and c - 2 <= 60 < c + s + 2):  # never on the camera
            w.height[r:r + s, c:c + s] = rng.uniform(1.0, 15.0)
        r, c = rng.integers(0, 110), rng.integers(0, 110)
        w.canopy_bot[r:r + 6, c:c + 6] = rng.uniform(3.2, 5.0)
        w.canopy_top[r:r + 6, c:c + 6] = rng.uniform(6.0, 10.0)
    spec = panorama.PanoramaSpec.full(12, 24)
    _, what, depth = panorama.render(w, 60.37, 60.61, spec, CLEAR_SKY, rng)
    ref_what, ref_dist = _brute_force(w, 60.37, 60.61, spec)
    assert np.array_equal(what, ref_what)
    exact = np.isin(what, (panorama.SIDE, panorama.CANOPY))
    assert np.allclose(depth[exact], ref_dist[exact])
    top = what == panorama.TOP  # the ground hit is refined within the last sample step
    assert np.all(depth[top] <= ref_dist[top] + 1e-5)


def test_aerial_lighting_and_cast_shadow_of_a_box():
    w = _blank_world(100)
    w.height[40:50, 40:50] = 10.0                                  # 5 m x 5 m x 10 m box
    sun = aerial.Sun(azimuth_deg=135.0, elevation_deg=45.0, sun_rgb=(1.0, 0.9, 0.8), sky_rgb=(0.2, 0.25, 0.3))
    lit, _ = aerial.shade(w, sun)
    mask = aerial.shadow_mask(w.height, w.cell_m, sun)
    # Analytic reference: the ray from a ground cell toward the sun (south-east, rising 1 m per m)
    # is blocked iff it meets the box before it has climbed 10 m. Cells within a cell or two of
    # the decision (box grown or shrunk by 1 m, heights +-1 m) are left out.
    rows, cols = np.mgrid[0:100, 0:100] + 0.5
    d = math.sqrt(0.5) / 0.5                                       # cells per metre, both axes

    def entry_exit(lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
        t = [(np.array(v) - x) / d for v in (lo, hi) for x in (rows, cols)]
        return np.maximum(np.minimum(t[0], t[2]), np.minimum(t[1], t[3])), \
            np.minimum(np.maximum(t[0], t[2]), np.maximum(t[1], t[3]))

    s_in, s_out = entry_exit(42.0, 48.0)
    g_in, g_out = entry_exit(38.0, 52.0)
    b_in, _ = entry_exit(40.0, 50.0)
    ground = w.height == 0
    shadowed = ground & (s_in < s_out) & (s_in > 0) & (s_in < 9.0)
    lit_ground = ground & ((g_in >= g_out) | (g_out < 0) | (g_in > 11.0))
    assert shadowed.sum() > 100
    assert mask[shadowed].all() and not mask[lit_ground].any()
    albedo = 0.3
    sky, sunc = np.array(sun.sky_rgb), np.array(sun.sun_rgb)
    core = shadowed & (b_in > 1.5) & (b_in < 8.0) & (s_out - s_in > 1.5)  # away from the blurred edge
    far = lit_ground & ((rows > 55) | (cols > 55))                  # south or east of the box: sunlit
    assert np.allclose(lit[core], albedo * sky, atol=1e-6)                           # ambient light only
    assert np.allclose(lit[far], albedo * (sky + sunc * math.sin(math.radians(45))), atol=1e-5)
    roof = np.zeros_like(ground)
    roof[42:48, 42:48] = True
    assert np.allclose(lit[roof], albedo * (sky + sunc * math.sin(math.radians(45))), atol=1e-5)


def test_colour_response_is_monotone_and_identity_is_plain_quantisation():
    x = np.linspace(0, 1, 256, dtype=np.float32)[:, None].repeat(3, axis=1)
    ident = colour.apply_colour(x, colour.ViewColour.identity())
    assert np.array_equal(ident[:, 0], np.round(np.linspace(0, 255, 256)).astype(np.uint8))
    look = colour.street_colour(np.random.default_rng(1))
    y = colour.apply_colour(x, replace(look, noise=0.0)).astype(int)
    assert np.all(np.diff(y, axis=0) >= 0)


def test_round_trip_through_the_loaders(written):
    from cbev.data.cvact import load_cvact
    from cbev.data.cvusa import load_cvusa
    from cbev.data.vigor import load_vigor

    for labels in ("corrected", "original"):
        idx = load_vigor(written / "vigor", labels=labels)
        assert len(idx.queries) == len(list((written / "vigor").glob("*/panorama/*.jpg")))
        assert len(idx.references) == 4 * MICRO["vigor"]["tiles_per_side"] ** 2
        assert set(idx.queries["split_same"]) == {"train", "test"}
        cross = idx.queries.groupby("city")["split_cross"].first().to_dict()
        assert cross == {"Chicago": "test", "NewYork": "train", "SanFrancisco": "test", "Seattle": "train"}
        assert all((idx.root / p).is_file() for p in list(idx.queries["path"]) + list(idx.references["path"]))
        ref = idx.references.iloc[idx.queries["pos"].to_numpy()]
        q = idx.queries
        drow, dcol = geo.latlon_to_pixel_offset(ref["lat"].to_numpy(), ref["lon"].to_numpy(),
                                                q["lat"].to_numpy(), q["lon"].to_numpy(), 20)
        if labels == "corrected":
            assert np.allclose(idx.queries["cam_row"] - 320, drow, atol=1e-6)
            assert np.allclose(idx.queries["cam_col"] - 320, dcol, atol=1e-6)
        sides = idx.references.groupby("city")["side_m"].mean()
        assert sides["SanFrancisco"] > sides["Chicago"] > sides["Seattle"]  # latitude-dependent resolution

    usa = load_cvusa(written / "cvusa")
    assert usa.queries["split_main"].value_counts().to_dict() == {"train": 12, "test": 6}
    assert np.allclose(usa.references["side_m"].min(), 224 * math.cos(math.radians(64.8378)), rtol=1e-3)
    assert np.allclose(usa.references["side_m"].max(), 224 * math.cos(math.radians(24.5551)), rtol=1e-3)
    town, cams = cvusa_town(0, 9, 0)  # Key West, 9 of the 18 cameras (2 towns)
    lat = usa.queries["lat"].to_numpy()
    assert np.isin(np.array([c.lat for c in cams]), lat).all()
    for c in cams:
        assert town.ground_world.kind[int(c.row), int(c.col)] in STREET_KINDS
    for split in ("train", "test"):  # both splits from both towns (one distribution)
        q = usa.queries[usa.queries["split_main"] == split]
        assert (q["lat"] < 30).any() and (q["lat"] > 60).any()

    act = load_cvact(written / "cvact")
    assert act.skipped == 0
    assert act.queries["split_val"].value_counts().to_dict() == {"train": 10, "test": 4, "": 6}
    assert act.queries["split_test"].value_counts().to_dict() == {"train": 10, "": 4, "test": 6}
    suburb, cams = cvact_suburb(0, 20, 0)
    got = np.stack([act.queries["lat"], act.queries["lon"]], axis=1)
    want = np.array([(c.lat, c.lon) for c in cams])
    assert np.allclose(np.sort(got, axis=0), np.sort(want, axis=0), atol=1e-9)  # UTM there and back
    for c in cams:
        assert suburb.ground_world.kind[int(c.row), int(c.col)] in STREET_KINDS


def test_cvact_mat_file_loads_like_the_real_one(written):
    mat = scipy.io.loadmat(written / "cvact" / "ACT_data.mat")
    ids = mat["panoIds"]
    n = 20
    assert ids.shape == (n,) and all(len(str(i)) == 22 for i in ids)
    assert mat["utm"].shape == (n, 2)
    keys = (("trainSet", "trainInd"), ("valSet", "valInd"), ("valSetAll", "valInd"))
    sets = [mat[s][f][0][0] for s, f in keys]  # the way code for the real file reads it
    assert [s.shape for s in sets] == [(10, 1), (4, 1), (6, 1)]
    rows = np.concatenate([s.ravel() for s in sets])
    assert sorted(rows.tolist()) == list(range(1, n + 1))  # 1-based, disjoint, complete
    names = {p.name for p in (written / "cvact" / "ANU_data_test" / "streetview").iterdir()}
    assert names == {f"{ids[i - 1]}_grdView.jpg" for i in sets[2].ravel()}


def test_config_errors_name_the_key(tmp_path):
    bad = copy.deepcopy(MICRO)
    bad["vigor"]["pano_size"] = [32, 48]
    with pytest.raises(ConfigError, match="2:1"):
        write_vigor(tmp_path, bad, 0)
    bad["vigor"] = dict(MICRO["vigor"], tiles_per_side=2)
    with pytest.raises(ConfigError) as err:
        write_vigor(tmp_path, bad, 0)
    assert err.value.key == "synthetic.vigor.tiles_per_side"
    assert not (tmp_path / "vigor").exists()


def test_defaults_match_the_shipped_config():
    import yaml

    config = Path(__file__).resolve().parents[1] / "config" / "config.yaml"
    assert yaml.safe_load(config.read_text())["synthetic"] == DEFAULTS


def test_sample_figure(written, tmp_path):
    out = write_sample_figure(written / "vigor", tmp_path / "fig.png", n=2, seed=0)
    with Image.open(out) as im:
        assert im.format == "PNG" and im.width > 200


def test_style_jitter_varies_the_cities_and_zero_changes_nothing(written, tmp_path):
    from cbev.data.synthetic.styles import varied_style

    base = VIGOR_STYLES["NewYork"]
    assert varied_style(base, np.random.default_rng(0), 0.0) is base
    a = varied_style(base, np.random.default_rng(0), 0.4)
    assert a == varied_style(base, np.random.default_rng(0), 0.4)  # seeded
    assert a.roof_palette != base.roof_palette and a.grid_angle_deg != base.grid_angle_deg
    assert all(0.02 <= v <= 0.98 for c in a.roof_palette + a.facade_palette for v in c)
    # An explicit 0 writes the very files of the hand-set styles; a strength changes the cities' look.
    write_vigor(tmp_path / "zero", {**MICRO["vigor"], "style_jitter": 0.0}, 0)
    ref, zero = _files(written / "vigor"), _files(tmp_path / "zero" / "vigor")
    assert sorted(ref) == sorted(zero)
    assert [k for k in ref if ref[k] != zero[k]] == ["synthetic.json"]  # only the recorded config differs
    write_vigor(tmp_path / "varied", {**MICRO["vigor"], "style_jitter": 0.4}, 0)
    varied = _files(tmp_path / "varied" / "vigor")
    tiles = [k for k in ref if "/satellite/" in k]
    assert sum(varied.get(k) != ref[k] for k in tiles) == len(tiles)
    meta = json.loads((tmp_path / "varied" / "vigor" / "synthetic.json").read_text())
    assert {c["style"] for c in meta["cities"].values()} == {f"{n}-varied" for n in VIGOR_STYLES}


SF_TREES = {"street_tree_spacing_m": 8, "street_tree_prob": 0.7, "park_tree_per_100m2": 1.2,
            "canopy_radius_m": [2.5, 4.5], "canopy_top_m": [8, 14]}


def test_style_overrides_change_the_named_city_alone(written, tmp_path):
    from cbev.data.synthetic.styles import overridden

    sf = overridden(VIGOR_STYLES["SanFrancisco"], SF_TREES, "k")
    assert (sf.street_tree_prob, sf.canopy_radius_m, sf.street_tree_spacing_m) == (0.7, (2.5, 4.5), 8.0)
    assert type(sf.street_tree_spacing_m) is float and type(sf.canopy_top_m[0]) is float  # as hand-set
    assert sf.roof_palette == VIGOR_STYLES["SanFrancisco"].roof_palette
    write_vigor(tmp_path / "w", {**MICRO["vigor"], "style_overrides": {"SanFrancisco": SF_TREES}}, 0)
    ref, new = _files(written / "vigor"), _files(tmp_path / "w" / "vigor")

    def others(files: dict) -> dict:  # every file of another city (its images and split lists)
        return {k: v for k, v in files.items() if "SanFrancisco" not in k.split("/") and k != "synthetic.json"}

    assert others(ref) == others(new) and len(others(ref)) > len(ref) // 2
    tiles = [k for k in ref if k.startswith("SanFrancisco/satellite/")]
    assert tiles and all(new.get(k) not in (None, ref[k]) for k in tiles)  # same tiles, other trees


@pytest.mark.parametrize("overrides, key", [
    ({"SanFrancisco": {"street_trees": 0.7}}, "synthetic.vigor.style_overrides.SanFrancisco.street_trees"),
    ({"SanFrancisco": {"canopy_radius_m": [2.5]}}, "synthetic.vigor.style_overrides.SanFrancisco.canopy_radius_m"),
    ({"Chicago": {"centre_line": 1}}, "synthetic.vigor.style_overrides.Chicago.centre_line"),
    ({"Chicago": {"roof_palette": [[0.5, 0.5]]}}, "synthetic.vigor.style_overrides.Chicago.roof_palette"),
    ({"Boston": {"street_tree_prob": 0.7}}, "synthetic.vigor.style_overrides.Boston"),
    ({"Seattle": {"lot_m": [24, 12]}}, "synthetic.vigor.style_overrides.Seattle.lot_m"),
    ({"Seattle": {"street_tree_prob": 1.5}}, "synthetic.vigor.style_overrides.Seattle.street_tree_prob"),
    ({"Seattle": {"road_m": [-1, 9]}}, "synthetic.vigor.style_overrides.Seattle.road_m"),
])
def test_bad_style_overrides_name_their_key_before_any_city_is_built(tmp_path, overrides, key, monkeypatch):
    from cbev.data.synthetic import vigor_writer

    def no_city(*args, **kwargs):
        raise AssertionError("a city was built before the overrides were checked")

    monkeypatch.setattr(vigor_writer, "vigor_city", no_city)
    with pytest.raises(ConfigError) as err:
        write_vigor(tmp_path, {**MICRO["vigor"], "style_overrides": overrides}, 0)
    assert err.value.key == key
    assert not (tmp_path / "vigor").exists()
