"""Tests for sim_server.mapfile: synthetic maps with known answers, every error case, real public maps."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from sim_server.mapfile import FREE, OCCUPIED, UNKNOWN, MapError, OccupancyMap, load_map_yaml

SHARED_MAPS = Path(__file__).resolve().parents[2].parent / "shared" / "maps"

BASE = {
    "resolution": 0.1,
    "origin": [0.0, 0.0, 0.0],
    "negate": 0,
    "occupied_thresh": 0.65,
    "free_thresh": 0.196,
}


def write_pgm(path: Path, pixels: np.ndarray, maxval: int = 255) -> Path:
    """Binary P5 by hand, so the loader is not tested against the writer it reads with."""
    h, w = pixels.shape
    dtype = ">u2" if maxval > 255 else "u1"
    path.write_bytes(f"P5\n# test\n{w} {h}\n{maxval}\n".encode() + pixels.astype(dtype).tobytes())
    return path


def write_png(path: Path, pixels: np.ndarray, mode: str) -> Path:
    Image.fromarray(pixels.astype(np.uint8), mode).save(path, "PNG")
    return path


def write_yaml(tmp_path: Path, image: str | None = "map.pgm", name: str = "map.yaml", **keys) -> Path:
    doc = {**BASE, **keys}
    if image is not None:
        doc["image"] = image
    doc = {k: v for k, v in doc.items() if v is not ...}  # ... drops a key
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def write_map(tmp_path: Path, pixels: np.ndarray, **keys) -> OccupancyMap:
    write_pgm(tmp_path / "map.pgm", pixels)
    return load_map_yaml(write_yaml(tmp_path, **keys))


def expected_trinary(values: np.ndarray, occ_below_or_eq: int, free_from: int) -> np.ndarray:
    """Per-value answer from integer bounds worked out by hand; flipped so row 0 is the image bottom."""
    out = np.full(values.shape, UNKNOWN, np.int8)
    out[values <= occ_below_or_eq] = OCCUPIED
    out[values >= free_from] = FREE
    return out[::-1]


ALL_VALUES = np.arange(256, dtype=np.uint8).reshape(16, 16)


# --- value interpretation -------------------------------------------------------------------------


def test_trinary_every_gray_value_default_thresholds(tmp_path):
    # p = (255 - v)/255 > 0.65  <=>  v < 89.25;  p < 0.196  <=>  v > 205.02
    m = write_map(tmp_path, ALL_VALUES)
    np.testing.assert_array_equal(m.cells, expected_trinary(ALL_VALUES, 89, 206))
    assert m.counts() == {"free": 50, "occupied": 90, "unknown": 116}
    assert m.cells[15 - 5, 13] == UNKNOWN  # 205, the value map_saver writes for unknown space
    assert m.cells.dtype == np.int8 and not m.cells.flags.writeable


def test_trinary_thresholds_are_strict(tmp_path):
    # 0.6 and 0.2 are hit exactly by v = 102 (p = 153/255) and v = 204 (p = 51/255): both stay UNKNOWN.
    m = write_map(tmp_path, ALL_VALUES, occupied_thresh=0.6, free_thresh=0.2)
    np.testing.assert_array_equal(m.cells, expected_trinary(ALL_VALUES, 101, 205))
    assert m.counts() == {"free": 51, "occupied": 102, "unknown": 103}


def test_negate_swaps_black_and_white(tmp_path):
    # p = v/255 > 0.65  <=>  v >= 166;  p < 0.196  <=>  v <= 49
    m = write_map(tmp_path, ALL_VALUES, negate=1)
    expected = np.full((16, 16), UNKNOWN, np.int8)
    expected[ALL_VALUES >= 166] = OCCUPIED
    expected[ALL_VALUES <= 49] = FREE
    np.testing.assert_array_equal(m.cells, expected[::-1])
    assert m.counts() == {"free": 50, "occupied": 90, "unknown": 116}


def test_negate_true_false_accepted_like_yaml_cpp(tmp_path):
    a = write_map(tmp_path, ALL_VALUES, negate=True)
    b = write_map(tmp_path, ALL_VALUES, negate=1)
    np.testing.assert_array_equal(a.cells, b.cells)


def test_mode_defaults_to_trinary_and_comments_are_ignored(tmp_path):
    write_pgm(tmp_path / "map.pgm", ALL_VALUES)
    path = tmp_path / "m.yaml"
    path.write_text(
        "# a comment\nimage: map.pgm  # trailing comment\nresolution: 0.1\norigin: [0, 0, 0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    explicit = load_map_yaml(write_yaml(tmp_path, mode="trinary"))
    np.testing.assert_array_equal(load_map_yaml(path).cells, explicit.cells)


def test_exponent_without_dot_reads_as_float(tmp_path):
    write_pgm(tmp_path / "map.pgm", ALL_VALUES)
    path = tmp_path / "m.yaml"
    path.write_text("image: map.pgm\nresolution: 5e-2\norigin: [0, 0, 0]\nnegate: 0\n")
    path.write_text(path.read_text() + "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    assert load_map_yaml(path).resolution_m == 0.05


def test_row_flip_and_world_frame(tmp_path):
    h, w, res, ox, oy = 5, 7, 0.1, -1.5, 2.25
    img = np.full((h, w), 255, np.uint8)
    img[0, 0] = 0  # image top-left
    img[h - 1, w - 1] = 205  # image bottom-right: unknown
    m = write_map(tmp_path, img, resolution=res, origin=[ox, oy, 0.0])
    assert m.cells[h - 1, 0] == OCCUPIED and m.cells[0, w - 1] == UNKNOWN
    assert m.counts() == {"free": h * w - 2, "occupied": 1, "unknown": 1}
    assert m.size_m == pytest.approx((w * res, h * res))
    assert m.origin_xy == (ox, oy) and m.resolution_m == res
    np.testing.assert_allclose(m.cell_center(h - 1, 0), [[ox + 0.05, oy + h * res - 0.05]])
    top_left_world = np.array([[ox + 0.01, oy + h * res - 0.01]])
    np.testing.assert_array_equal(m.world_to_cell(top_left_world), [[h - 1, 0]])
    np.testing.assert_array_equal(m.world_to_cell([[ox - 0.01, oy + h * res + 0.01]]), [[h, -1]])
    assert m.obstacle.sum() == 2 and m.obstacle[h - 1, 0] and m.obstacle[0, w - 1]


def test_png_gray_matches_pgm(tmp_path):
    write_png(tmp_path / "map.png", ALL_VALUES, "L")
    png = load_map_yaml(write_yaml(tmp_path, image="map.png", name="png.yaml"))
    np.testing.assert_array_equal(png.cells, write_map(tmp_path, ALL_VALUES).cells)


def test_png_rgb_channels_are_averaged(tmp_path):
    rgb = np.array([[[255, 255, 0], [255, 255, 150], [0, 0, 255], [10, 10, 10]]], np.uint8)
    # averages 170 (p 0.33), 220 (p 0.14), 85 (p 0.67), 10 (p 0.96)
    write_png(tmp_path / "map.png", rgb, "RGB")
    m = load_map_yaml(write_yaml(tmp_path, image="map.png"))
    assert m.cells.tolist() == [[UNKNOWN, FREE, OCCUPIED, OCCUPIED]]


RGBA = np.array([[[255, 255, 255, 255], [255, 255, 255, 0], [0, 0, 0, 0], [255, 255, 255, 200], [150, 150, 150, 255]]])


def test_rgba_trinary_averages_alpha_in(tmp_path):
    # (3*mean + alpha)/4: 255 free; 191.25 (p 0.25) unknown; 0 occupied; 241.25 (p 0.054) free; 150 (p 0.41)
    write_png(tmp_path / "map.png", RGBA, "RGBA")
    m = load_map_yaml(write_yaml(tmp_path, image="map.png"))
    assert m.cells.tolist() == [[FREE, UNKNOWN, OCCUPIED, FREE, UNKNOWN]]


def test_rgba_scale_transparent_is_unknown(tmp_path):
    write_png(tmp_path / "map.png", RGBA, "RGBA")
    m = load_map_yaml(write_yaml(tmp_path, image="map.png", mode="scale"))
    assert m.cells.tolist() == [[FREE, UNKNOWN, UNKNOWN, UNKNOWN, UNKNOWN]]


def test_gray_alpha_png(tmp_path):
    la = np.array([[[255, 255], [255, 0], [0, 255], [240, 128]]], np.uint8)
    # trinary (3g + a)/4: 255 free, 191.25 unknown, 63.75 (p 0.75) occupied, 212 (p 0.169) free
    write_png(tmp_path / "map.png", la, "LA")
    assert load_map_yaml(write_yaml(tmp_path, image="map.png")).cells.tolist() == [[FREE, UNKNOWN, OCCUPIED, FREE]]
    scale = load_map_yaml(write_yaml(tmp_path, image="map.png", mode="scale"))
    assert scale.cells.tolist() == [[FREE, UNKNOWN, OCCUPIED, UNKNOWN]]


def test_scale_mode_in_between_is_unknown(tmp_path):
    m = write_map(tmp_path, ALL_VALUES, mode="scale")
    np.testing.assert_array_equal(m.cells, expected_trinary(ALL_VALUES, 89, 206))


def test_palette_png(tmp_path):
    im = Image.fromarray(np.array([[0, 1, 2]], np.uint8), "P")
    im.putpalette([0, 0, 0, 255, 255, 255, 205, 205, 205])
    im.save(tmp_path / "map.png")
    assert load_map_yaml(write_yaml(tmp_path, image="map.png")).cells.tolist() == [[OCCUPIED, FREE, UNKNOWN]]


@pytest.mark.parametrize("negate", [0, 1])
def test_raw_mode(tmp_path, negate):
    img = np.array([[0, 100, 1, 99, 101, 255]], np.uint8)
    m = write_map(tmp_path, img, mode="raw", negate=negate)
    assert m.cells.tolist() == [[FREE, OCCUPIED, UNKNOWN, UNKNOWN, UNKNOWN, UNKNOWN]]


@pytest.mark.parametrize("maxval", [65535, 1000])
def test_16bit_pgm(tmp_path, maxval):
    vals = np.array([[0, maxval, maxval // 2, round(0.9 * maxval)]], np.uint16)
    write_pgm(tmp_path / "map.pgm", vals, maxval)
    m = load_map_yaml(write_yaml(tmp_path))
    assert m.cells.tolist() == [[OCCUPIED, FREE, UNKNOWN, FREE]]


def test_image_paths_relative_to_yaml_and_absolute(tmp_path, monkeypatch):
    (tmp_path / "maps" / "img").mkdir(parents=True)
    write_pgm(tmp_path / "maps" / "img" / "a.pgm", ALL_VALUES)
    rel = write_yaml(tmp_path / "maps", image="img/a.pgm")
    monkeypatch.chdir(tmp_path)  # the image must be found from the yaml's folder, not the cwd
    assert load_map_yaml(Path("maps/map.yaml")).counts()["free"] == 50
    assert load_map_yaml(str(rel)).source == str(rel)
    absolute = write_yaml(tmp_path, image=str(tmp_path / "maps" / "img" / "a.pgm"), name="abs.yaml")
    assert load_map_yaml(absolute).counts()["occupied"] == 90


# --- OccupancyMap ---------------------------------------------------------------------------------


def test_from_array_and_properties():
    cells = np.array([[FREE, OCCUPIED, UNKNOWN], [FREE, FREE, FREE]])
    m = OccupancyMap.from_array(cells, 0.5, (1.0, -2.0))
    assert m.source == "<array>" and m.cells.dtype == np.int8
    assert m.counts() == {"free": 4, "occupied": 1, "unknown": 1}
    assert m.size_m == (1.5, 1.0)
    assert m.obstacle.tolist() == [[False, True, True], [False, False, False]]
    cells[0, 0] = OCCUPIED  # the map keeps its own copy
    assert m.cells[0, 0] == FREE
    with pytest.raises(ValueError):
        m.cells[0, 0] = OCCUPIED


def test_world_to_cell_round_trips_cell_centres():
    rng = np.random.default_rng(3)
    m = OccupancyMap.from_array(np.zeros((40, 60), np.int8), 0.25, (-3.0, 7.5))
    rows, cols = rng.integers(-5, 45, 200), rng.integers(-5, 65, 200)
    centres = m.cell_center(rows, cols)
    np.testing.assert_array_equal(m.world_to_cell(centres), np.column_stack((rows, cols)))
    jitter = centres + rng.uniform(-0.124, 0.124, centres.shape)
    np.testing.assert_array_equal(m.world_to_cell(jitter), np.column_stack((rows, cols)))
    with pytest.raises(ValueError, match="shape"):
        m.world_to_cell(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        m.world_to_cell([[math.nan, 0.0]])


@pytest.mark.parametrize(
    ("cells", "res", "origin", "match"),
    [
        (np.array([FREE, FREE]), 0.1, (0, 0), "2-D integer array"),
        (np.zeros((0, 3), np.int8), 0.1, (0, 0), "non-empty"),
        (np.array([[0, 2]]), 0.1, (0, 0), "other than"),
        (np.array([[0.0, 1.0]]), 0.1, (0, 0), "integer array, got float64"),
        (np.zeros((2, 2), np.int8), 0.0, (0, 0), "resolution must be > 0"),
        (np.zeros((2, 2), np.int8), math.nan, (0, 0), "finite"),
        (np.zeros((2, 2), np.int8), 0.1, (0, math.inf), "finite"),
        (np.zeros((2, 2), np.int8), 0.1, (0, 0, 0), r"\(x, y\)"),
    ],
)
def test_from_array_rejects(cells, res, origin, match):
    with pytest.raises(MapError, match=match):
        OccupancyMap.from_array(cells, res, origin)


# --- errors ---------------------------------------------------------------------------------------


def expect_error(path: Path, *fragments: str) -> str:
    with pytest.raises(MapError) as info:
        load_map_yaml(path)
    msg = str(info.value)
    assert str(path) in msg
    for fragment in fragments:
        assert fragment in msg, msg
    return msg


def test_missing_yaml(tmp_path):
    expect_error(tmp_path / "nope.yaml", "does not exist")


def test_unreadable_yaml(tmp_path):
    expect_error(tmp_path, "cannot read")  # a directory
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(b"image: caf\xe9.pgm\n")
    expect_error(bad, "cannot read")


@pytest.mark.parametrize(
    ("text", "fragment"),
    [("", "mapping"), ("- a\n- b\n", "values, got list"), ("just a string\n", "values, got str")],
)
def test_yaml_not_a_mapping(tmp_path, text, fragment):
    path = tmp_path / "m.yaml"
    path.write_text(text)
    expect_error(path, fragment)


@pytest.mark.parametrize(
    ("text", "line"),
    [("image: [unclosed\n", 2), ("a: 1\n  b: 2\n", 2), ("a: 1\n---\nb: 2\n", 2), ("\tx: 1\n", 1)],
)
def test_bad_yaml_syntax(tmp_path, text, line):
    path = tmp_path / "m.yaml"
    path.write_text(text)
    expect_error(path, "invalid YAML", f"line {line},")


def test_duplicate_key(tmp_path):
    path = write_yaml(tmp_path)
    path.write_text(path.read_text() + "resolution: 0.2\n")
    expect_error(path, "duplicate key 'resolution'")


@pytest.mark.parametrize("key", ["image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"])
def test_missing_required_key(tmp_path, key):
    write_pgm(tmp_path / "map.pgm", ALL_VALUES)
    expect_error(write_yaml(tmp_path, **{key: ...}), "missing required", key)


def test_unknown_key(tmp_path):
    write_pgm(tmp_path / "map.pgm", ALL_VALUES)
    expect_error(write_yaml(tmp_path, colour="blue"), "unknown key", "colour")


@pytest.mark.parametrize(
    ("keys", "fragments"),
    [
        ({"resolution": "0.05"}, ("resolution must be a number", "str")),
        ({"resolution": True}, ("resolution must be a number", "bool")),
        ({"resolution": math.nan}, ("resolution must be finite",)),
        ({"resolution": math.inf}, ("resolution must be finite",)),
        ({"resolution": 0}, ("resolution must be > 0",)),
        ({"resolution": -0.05}, ("resolution must be > 0",)),
        ({"origin": "0 0 0"}, ("origin must be a list",)),
        ({"origin": [0.0, 0.0]}, ("origin must be a list", "3")),
        ({"origin": [0.0, 0.0, 0.0, 0.0]}, ("origin must be a list",)),
        ({"origin": [0.0, "x", 0.0]}, ("origin[1] must be a number",)),
        ({"origin": [math.nan, 0.0, 0.0]}, ("origin[0] must be finite",)),
        ({"origin": [0.0, 0.0, 0.5]}, ("yaw 0.5 is unsupported",)),
        ({"negate": 2}, ("negate must be 0 or 1",)),
        ({"negate": 0.5}, ("negate must be 0 or 1",)),
        ({"negate": "no way"}, ("negate must be 0 or 1",)),
        ({"occupied_thresh": 1.5}, ("occupied_thresh must be in [0, 1]",)),
        ({"free_thresh": -0.1}, ("free_thresh must be in [0, 1]",)),
        ({"occupied_thresh": "high"}, ("occupied_thresh must be a number",)),
        ({"free_thresh": 0.65}, ("free_thresh 0.65 must be < occupied_thresh 0.65",)),
        ({"free_thresh": 0.8}, ("must be < occupied_thresh",)),
        ({"mode": "fancy"}, ("unknown mode 'fancy'",)),
        ({"mode": 3}, ("unknown mode 3",)),
        ({"image": ""}, ("image must be a non-empty file name",)),
        ({"image": ["a.pgm"]}, ("image must be a non-empty file name",)),
    ],
)
def test_bad_values(tmp_path, keys, fragments):
    write_pgm(tmp_path / "map.pgm", ALL_VALUES)
    expect_error(write_yaml(tmp_path, **keys), *fragments)


def test_image_missing(tmp_path):
    expect_error(write_yaml(tmp_path, image="gone.pgm"), "gone.pgm", "does not exist")


def test_image_empty(tmp_path):
    (tmp_path / "map.pgm").write_bytes(b"")
    expect_error(write_yaml(tmp_path), "map.pgm", "empty")


def test_image_not_an_image(tmp_path):
    (tmp_path / "map.pgm").write_text("this is not a picture\n")
    expect_error(write_yaml(tmp_path), "map.pgm", "not an image")


def test_image_truncated(tmp_path):
    (tmp_path / "map.pgm").write_bytes(b"P5\n4 4\n255\n\x00\x00")
    expect_error(write_yaml(tmp_path), "map.pgm", "cannot read", "truncated")


def test_image_is_a_directory(tmp_path):
    (tmp_path / "map.pgm").mkdir()
    expect_error(write_yaml(tmp_path), "map.pgm", "cannot read")


# --- real public maps -----------------------------------------------------------------------------


def read_pgm_by_hand(path: Path) -> np.ndarray:
    """P5 with maxval 255: whitespace-separated header tokens, '#' comments, one whitespace, then bytes."""
    data = path.read_bytes()
    tokens: list[bytes] = []
    i = 0
    while len(tokens) < 4:
        if data[i : i + 1] == b"#":
            i = data.index(b"\n", i) + 1
        elif data[i : i + 1].isspace():
            i += 1
        else:
            j = i
            while not data[j : j + 1].isspace() and data[j : j + 1] != b"#":
                j += 1
            tokens.append(data[i:j])
            i = j
    magic, w, h, maxval = tokens[0], int(tokens[1]), int(tokens[2]), int(tokens[3])
    assert magic == b"P5" and maxval == 255
    raster = np.frombuffer(data, np.uint8, count=w * h, offset=i + 1)
    assert len(data) == i + 1 + w * h
    return raster.reshape(h, w)


REAL_MAPS = [
    ("willow_garage", "willow-full-0.05.yaml", (58.25, 47.25)),
    ("aws_small_house", "map.yaml", (25.0, 25.0)),
    ("nav2_depot", "depot.yaml", (30.2, 15.35)),
    ("nav2_depot", "depot_strict.yaml", (30.2, 15.35)),
    ("movingai_maze_128_10", "maze-128-128-10.yaml", (32.0, 32.0)),
]


def real_yaml(folder: str, name: str) -> Path:
    path = SHARED_MAPS / folder / name
    if not path.is_file():
        pytest.skip(f"shared map {path} not present (public maps live outside the repo in ../shared/maps)")
    return path


@pytest.mark.parametrize(("folder", "name", "size"), REAL_MAPS)
def test_real_map_matches_hand_computation(folder, name, size):
    path = real_yaml(folder, name)
    meta = yaml.safe_load(path.read_text())
    assert meta.get("mode", "trinary") == "trinary" and meta["negate"] == 0
    v = read_pgm_by_hand(path.parent / meta["image"]).astype(np.float64)
    p = (255.0 - v) / 255.0
    expected = np.where(p > meta["occupied_thresh"], OCCUPIED, np.where(p < meta["free_thresh"], FREE, UNKNOWN))

    m = load_map_yaml(path)
    np.testing.assert_array_equal(m.cells, expected[::-1])
    assert m.size_m == pytest.approx(size)
    assert m.origin_xy == (meta["origin"][0], meta["origin"][1])
    assert m.resolution_m == meta["resolution"]
    assert m.counts() == {
        "free": int((expected == FREE).sum()),
        "occupied": int((expected == OCCUPIED).sum()),
        "unknown": int((expected == UNKNOWN).sum()),
    }
    assert m.counts()["free"] > 0 and m.counts()["occupied"] > 0


def test_depot_strict_has_more_unknown():
    loose = load_map_yaml(real_yaml("nav2_depot", "depot.yaml")).counts()
    strict = load_map_yaml(real_yaml("nav2_depot", "depot_strict.yaml")).counts()
    assert strict["unknown"] > loose["unknown"]
    assert strict["occupied"] == loose["occupied"]
    assert strict["free"] + strict["unknown"] == loose["free"] + loose["unknown"]
