"""maps.io: map_server YAML + image reading and writing, checked against hand-computed values
and against an independent per-pixel transcription of nav2's map_io.cpp loop."""

from __future__ import annotations

import math
import os
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from maps import io as mio
from maps.environment import Environment, MagneticAnomaly
from maps.errors import BadInputError
from maps.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from maps.io import read_map, write_map

# a 2 x 3 image: top row first, as in the file
IMG = np.array([[0, 254, 205], [255, 100, 180]], dtype=np.uint8)


def _yaml(path: Path, image: object = "m.pgm", **fields: object) -> Path:
    fields["image"] = image
    doc: dict[str, object] = {
        "image": "m.pgm",
        "resolution": 0.1,
        "origin": [0.0, 0.0, 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    for k, v in fields.items():
        if v is _DROP:
            doc.pop(k, None)
        else:
            doc[k] = v
    path.write_text(yaml.safe_dump(doc))
    return path


_DROP = object()


def png_bytes(arr: np.ndarray, color_type: int, depth: int = 8) -> bytes:
    """A minimal PNG (no filtering) of ``arr``: (H, W) grey, (H, W, 2) grey+alpha,
    (H, W, 3) RGB or (H, W, 4) RGBA — cv2 cannot write grey+alpha, so tests build it."""
    h, w = arr.shape[:2]
    dt = ">u2" if depth == 16 else np.uint8
    raw = b"".join(b"\x00" + np.ascontiguousarray(arr[r]).astype(dt).tobytes() for r in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(tag + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", w, h, depth, color_type, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


def reference_nav2(
    pixels: np.ndarray,
    maxval: int,
    has_alpha: bool,
    mode: str,
    negate: bool,
    occ_t: float,
    free_t: float,
) -> np.ndarray:
    """nav2 map_io.cpp loadMapFromFile, transcribed pixel by pixel (channels R, G, B[, A]);
    returns nav_msgs data with row 0 = image bottom row."""
    h, w = pixels.shape[:2]
    out = np.zeros((h, w), np.int8)
    for y in range(h):
        for x in range(w):
            px = [float(v) for v in np.atleast_1d(pixels[y, x])]
            if len(px) == 1:
                rgb, alpha = [px[0]] * 3, float(maxval)
            elif len(px) == 2:
                rgb, alpha = [px[0]] * 3, px[1]
            elif len(px) == 3:
                rgb, alpha = px, float(maxval)
            else:
                rgb, alpha = px[:3], px[3]
            channels = list(rgb)
            if mode == "trinary" and has_alpha:
                channels.append(alpha)
            shade = (sum(channels) / len(channels)) / maxval
            occ = shade if negate else 1.0 - shade
            if mode == "trinary":
                cell = 100 if occ_t < occ else 0 if occ < free_t else -1
            elif mode == "scale":
                if alpha != maxval:
                    cell = -1
                elif occ_t < occ:
                    cell = 100
                elif occ < free_t:
                    cell = 0
                else:
                    cell = int(np.rint((occ - free_t) / (occ_t - free_t) * 100.0))
            else:
                v = round(shade * 255)
                cell = v if 0 <= v <= 100 else -1
            out[h - 1 - y, x] = cell
    return out


# ---------------------------------------------------------------------------------- reading
@pytest.mark.parametrize(
    ("negate", "expected"),
    [
        # grid row 0 = image bottom row (255, 100, 180); row 1 = image top row (0, 254, 205)
        (0, [[FREE, UNKNOWN, UNKNOWN], [OCCUPIED, FREE, UNKNOWN]]),
        (1, [[OCCUPIED, UNKNOWN, OCCUPIED], [FREE, OCCUPIED, OCCUPIED]]),
    ],
)
def test_trinary_known_pgm(tmp_path: Path, negate: int, expected: list[list[int]]) -> None:
    cv2.imwrite(str(tmp_path / "m.pgm"), IMG)
    m = read_map(_yaml(tmp_path / "m.yaml", negate=negate))
    assert m.mode == "trinary" and m.negate == bool(negate)
    assert m.data.tolist() == expected
    assert m.grid.states().tolist() == expected
    assert (m.grid.width, m.grid.height, m.grid.resolution) == (3, 2, 0.1)
    f = m.fractions()
    flat = np.array(expected).ravel()
    assert f["free"] == pytest.approx(np.mean(flat == FREE))
    assert f["occupied"] == pytest.approx(np.mean(flat == OCCUPIED))
    assert f["unknown"] == pytest.approx(np.mean(flat == UNKNOWN))


def test_205_is_unknown_and_254_free_with_default_thresholds(tmp_path: Path) -> None:
    # (255 - 205) / 255 = 0.19608 > 0.196: the reason map_saver writes 205 for unknown
    cv2.imwrite(str(tmp_path / "m.pgm"), np.array([[205, 254, 0]], np.uint8))
    m = read_map(_yaml(tmp_path / "m.yaml"))
    assert m.data.tolist() == [[UNKNOWN, FREE, OCCUPIED]]


def test_scale_mode_keeps_intermediate_probability(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "m.pgm"), IMG)
    m = read_map(_yaml(tmp_path / "m.yaml", mode="scale"))
    # pixel 100: occ = 155/255, 100 (occ - 0.196) / (0.65 - 0.196) = 90.7 -> 91
    # pixel 180: occ = 75/255 -> 21.6 -> 22; pixel 205: occ = 0.19608 -> rint(0.04) = 0 (free)
    assert m.data.tolist() == [[0, 91, 22], [100, 0, 0]]
    assert m.grid.prob[0, 1] == pytest.approx(155 / 255, abs=1e-6)
    assert m.grid.prob[0, 2] == pytest.approx(75 / 255, abs=1e-6)
    # states() agrees with map_server on the cells it calls free / occupied
    st_ = m.grid.states()
    assert (st_ == FREE).tolist() == (m.data == 0).tolist()
    assert (st_ == OCCUPIED).tolist() == (m.data == 100).tolist()


@pytest.mark.parametrize("negate", [0, 1])
def test_raw_mode_value_is_the_occupancy(tmp_path: Path, negate: int) -> None:
    cv2.imwrite(str(tmp_path / "m.pgm"), np.array([[0, 50, 100], [101, 255, 7]], np.uint8))
    m = read_map(_yaml(tmp_path / "m.yaml", mode="raw", negate=negate))
    assert m.data.tolist() == [[-1, -1, 7], [0, 50, 100]]  # nav2 ignores negate in raw mode
    np.testing.assert_allclose(m.grid.prob[1], [0.0, 0.5, 1.0], atol=1e-7)
    assert np.isnan(m.grid.prob[0, :2]).all()
    # the summary counts what flights use: the thresholds (0.196, 0.65) on value / 100, so
    # 7 is free as well as 0, 50 unknown, 100 occupied
    assert m.grid.states().tolist() == [[UNKNOWN, UNKNOWN, FREE], [FREE, UNKNOWN, OCCUPIED]]
    assert m.fractions() == pytest.approx({"free": 2 / 6, "occupied": 1 / 6, "unknown": 3 / 6})


def test_16_bit_pgm(tmp_path: Path) -> None:
    # occ = 1 - v / 65535: 0.183 free, 0.390 unknown, 0.656 occupied, 1.0 occupied
    img = np.array([[65535 - 12000, 40000, 65535 - 43000, 0]], np.uint16)
    assert cv2.imwrite(str(tmp_path / "m.pgm"), img)
    m = read_map(_yaml(tmp_path / "m.yaml"))
    assert m.data.tolist() == [[FREE, UNKNOWN, OCCUPIED, OCCUPIED]]


def test_pgm_maxval_is_honoured(tmp_path: Path) -> None:
    (tmp_path / "m.pgm").write_bytes(b"P5\n# a comment\n3 1\n100\n" + bytes([0, 100, 50]))
    m = read_map(_yaml(tmp_path / "m.yaml"))
    assert m.data.tolist() == [[OCCUPIED, FREE, UNKNOWN]]


def test_ascii_pgm(tmp_path: Path) -> None:
    (tmp_path / "m.pgm").write_text("P2\n3 1\n255\n0 254 205\n")
    assert read_map(_yaml(tmp_path / "m.yaml")).data.tolist() == [[OCCUPIED, FREE, UNKNOWN]]


@pytest.mark.parametrize("depth", [8, 16])
def test_grey_alpha_png(tmp_path: Path, depth: int) -> None:
    mx = 255 if depth == 8 else 65535
    # (grey, alpha): opaque white, transparent white, transparent black, opaque black, half
    ga = np.array([[[mx, mx], [mx, 0], [0, 0], [0, mx], [mx, mx // 2]]], dtype=np.int64)
    (tmp_path / "m.png").write_bytes(png_bytes(ga, 4, depth))
    tri = read_map(_yaml(tmp_path / "t.yaml", image="m.png"))
    # trinary averages alpha in: transparent white -> shade 3/4 -> occ 0.25 -> unknown
    assert tri.data.tolist() == [[FREE, UNKNOWN, OCCUPIED, OCCUPIED, FREE]]
    sc = read_map(_yaml(tmp_path / "s.yaml", image="m.png", mode="scale"))
    # scale: anything not fully opaque is unknown
    assert sc.data.tolist() == [[FREE, UNKNOWN, UNKNOWN, OCCUPIED, UNKNOWN]]
    for m in (tri, sc):
        ref = reference_nav2(ga, mx, True, m.mode, False, 0.65, 0.196)
        assert m.data.tolist() == ref.tolist()


def test_rgb_and_rgba_png_are_averaged(tmp_path: Path) -> None:
    rgb = np.array([[[255, 0, 0], [255, 255, 0], [255, 255, 255]]], np.int64)
    (tmp_path / "c.png").write_bytes(png_bytes(rgb, 2))
    m = read_map(_yaml(tmp_path / "c.yaml", image="c.png"))
    # mean 85 -> occ 0.667 occupied; mean 170 -> occ 0.333 unknown; white free
    assert m.data.tolist() == [[OCCUPIED, UNKNOWN, FREE]]
    rgba = np.array([[[255, 255, 255, 255], [255, 255, 255, 0], [0, 0, 0, 255]]], np.int64)
    (tmp_path / "a.png").write_bytes(png_bytes(rgba, 6))
    m = read_map(_yaml(tmp_path / "a.yaml", image="a.png"))
    assert (
        m.data.tolist() == reference_nav2(rgba, 255, True, "trinary", False, 0.65, 0.196).tolist()
    )
    assert m.data.tolist() == [[FREE, UNKNOWN, OCCUPIED]]


def test_nonzero_origin_yaw(tmp_path: Path) -> None:
    img = np.full((4, 3), 254, np.uint8)
    img[0, 2] = 0  # top-right pixel: grid cell (ix, iy) = (2, 3)
    cv2.imwrite(str(tmp_path / "m.pgm"), img)
    m = read_map(_yaml(tmp_path / "m.yaml", resolution=0.5, origin=[1.0, 2.0, math.pi / 2]))
    g = m.grid
    assert g.origin == pytest.approx((1.0, 2.0, math.pi / 2))
    # cell (2, 3) centre in the grid frame: (1.25, 1.75) m; rotated +90 deg: (-1.75, 1.25)
    p = np.array([1.0 - 1.75, 2.0 + 1.25])
    assert g.world_to_cell(p).tolist() == [2, 3]
    assert g.state_at(p) == OCCUPIED
    assert g.state_at(np.array([1.0 + 1.25, 2.0 - 1.75])) == UNKNOWN  # yaw ignored: outside


def test_relative_image_path_is_relative_to_the_yaml(tmp_path: Path, monkeypatch) -> None:
    (tmp_path / "img").mkdir()
    cv2.imwrite(str(tmp_path / "img" / "m.pgm"), IMG)
    y = _yaml(tmp_path / "m.yaml", image="img/m.pgm")
    monkeypatch.chdir("/")
    m = read_map(y)
    assert m.image_path == tmp_path / "img" / "m.pgm"
    assert m.data.shape == (2, 3)


def test_absolute_image_path(tmp_path: Path) -> None:
    other = tmp_path / "elsewhere"
    other.mkdir()
    cv2.imwrite(str(other / "m.pgm"), IMG)
    (tmp_path / "maps").mkdir()
    m = read_map(_yaml(tmp_path / "maps" / "m.yaml", image=str(other / "m.pgm")))
    assert m.image_path == other / "m.pgm"


def test_numeric_strings_are_accepted_like_yaml_cpp(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "m.pgm"), IMG)
    (tmp_path / "m.yaml").write_text(
        "image: m.pgm\nresolution: 5e-2\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    assert read_map(tmp_path / "m.yaml").grid.resolution == 0.05


def test_tabs_between_tokens_are_read_as_spaces_like_yaml_cpp(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "m.pgm"), IMG)
    (tmp_path / "m.yaml").write_text(
        "image:\tm.pgm\nresolution:\t0.05\norigin: [1.5,\t-2, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65 \t# a comment\nfree_thresh: 0.196\n"
    )
    m = read_map(tmp_path / "m.yaml")
    assert m.grid.resolution == 0.05 and m.grid.origin[:2] == (1.5, -2.0)
    assert m.grid.occupied_thresh == 0.65


def test_tab_indentation_is_refused_naming_the_line(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "m.pgm"), IMG)
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.05\n\torigin: [0, 0, 0]\n")
    with pytest.raises(BadInputError, match="line 3.*a tab indents the line"):
        read_map(tmp_path / "m.yaml")


def test_quadnav_section_is_parsed(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "m.pgm"), IMG)
    q = {
        "ceiling_z_m": 3.2,
        "magnetic_anomalies": [{"x": 1, "y": 2.5, "radius_m": 1.5, "heading_offset_rad": -0.3}],
    }
    m = read_map(_yaml(tmp_path / "m.yaml", quadnav=q))
    assert m.environment == Environment(0.0, 3.2, (MagneticAnomaly(1.0, 2.5, 1.5, -0.3),))
    assert read_map(_yaml(tmp_path / "n.yaml")).environment == Environment()


# ---------------------------------------------------------------------------------- bad files
BAD_CASES = {
    "missing_file": ("nosuch.yaml", None, None),
    "yaml_syntax": ("m.yaml", "image: [m.pgm\nresolution: 0.1\n", "line"),
    "not_a_mapping": ("m.yaml", "- 1\n- 2\n", None),
    "empty_yaml": ("m.yaml", "", None),
    "binary_yaml": ("m.yaml", b"P5\n3 2\n255\n\x00\xfe\xcd\xff\x64\xb4", None),
    "missing_resolution": ("m.yaml", {"resolution": _DROP}, "resolution"),
    "text_resolution": ("m.yaml", {"resolution": "fine"}, "resolution"),
    "zero_resolution": ("m.yaml", {"resolution": 0}, "resolution"),
    "negative_resolution": ("m.yaml", {"resolution": -0.05}, "resolution"),
    "nan_resolution": ("m.yaml", {"resolution": float("nan")}, "resolution"),
    "missing_origin": ("m.yaml", {"origin": _DROP}, "origin"),
    "short_origin": ("m.yaml", {"origin": [0.0, 1.0]}, "origin"),
    "text_origin": ("m.yaml", {"origin": [0.0, "a", 0.0]}, "origin"),
    "scalar_origin": ("m.yaml", {"origin": 3.0}, "origin"),
    "missing_occupied": ("m.yaml", {"occupied_thresh": _DROP}, "occupied_thresh"),
    "text_free": ("m.yaml", {"free_thresh": "low"}, "free_thresh"),
    "thresholds_out_of_order": ("m.yaml", {"free_thresh": 0.7}, "free_thresh"),
    "equal_thresholds": ("m.yaml", {"free_thresh": 0.65}, "free_thresh"),
    "threshold_above_one": ("m.yaml", {"occupied_thresh": 1.5}, "occupied_thresh"),
    "threshold_negative": ("m.yaml", {"free_thresh": -0.1}, "free_thresh"),
    "unknown_mode": ("m.yaml", {"mode": "fancy"}, "mode"),
    "bad_negate": ("m.yaml", {"negate": 2}, "negate"),
    "missing_image_key": ("m.yaml", {"image": _DROP}, "image"),
    "missing_image": ("m.yaml", {"image": "absent.pgm"}, "image"),
    "empty_image": ("m.yaml", {"image": "empty.pgm"}, "image"),
    "garbage_image": ("m.yaml", {"image": "garbage.png"}, "image"),
    "image_is_dir": ("m.yaml", {"image": "adir"}, "image"),
    "quadnav_not_mapping": ("m.yaml", {"quadnav": [1, 2]}, "quadnav"),
    "quadnav_unknown_key": ("m.yaml", {"quadnav": {"ceiling": 3}}, "quadnav.ceiling"),
    "quadnav_low_ceiling": (
        "m.yaml",
        {"quadnav": {"floor_z_m": 1.0, "ceiling_z_m": 0.5}},
        "quadnav.ceiling_z_m",
    ),
    "quadnav_bad_anomaly": (
        "m.yaml",
        {
            "quadnav": {
                "magnetic_anomalies": [{"x": 0, "y": 0, "radius_m": -1, "heading_offset_rad": 0}]
            }
        },
        "quadnav.magnetic_anomalies[0].radius_m",
    ),
    "quadnav_anomaly_missing_key": (
        "m.yaml",
        {"quadnav": {"magnetic_anomalies": [{"x": 0, "y": 0, "radius_m": 1}]}},
        "quadnav.magnetic_anomalies[0].heading_offset_rad",
    ),
}


def make_bad_case(tmp_path: Path, name: str) -> tuple[Path, str | None]:
    """Create the files of one BAD_CASES entry; return the YAML path and the expected field."""
    fname, content, fld = BAD_CASES[name]
    cv2.imwrite(str(tmp_path / "m.pgm"), IMG)
    (tmp_path / "empty.pgm").write_bytes(b"")
    (tmp_path / "garbage.png").write_bytes(b"this is not an image")
    (tmp_path / "adir").mkdir(exist_ok=True)
    path = tmp_path / fname
    if isinstance(content, dict):
        _yaml(path, **content)
    elif isinstance(content, str):
        path.write_text(content)
    elif isinstance(content, bytes):
        path.write_bytes(content)
    return path, fld


@pytest.mark.parametrize("name", sorted(BAD_CASES))
def test_bad_files_raise_bad_input_naming_file_and_field(tmp_path: Path, name: str) -> None:
    path, fld = make_bad_case(tmp_path, name)
    with pytest.raises(BadInputError) as err:
        read_map(path)
    assert err.value.source == str(path)
    if fld == "line":
        assert err.value.field is not None and err.value.field.startswith("line ")
    elif fld is not None:
        assert err.value.field == fld
    assert "\n" not in str(err.value)


def test_directory_given_as_yaml(tmp_path: Path) -> None:
    with pytest.raises(BadInputError, match="directory"):
        read_map(tmp_path)


# ---------------------------------------------------------------------------------- writing
def _sample_grid(origin=(-1.5, 2.25, 0.3)) -> OccupancyGrid:
    rng = np.random.default_rng(7)
    states = rng.choice(np.array([FREE, OCCUPIED, UNKNOWN], np.int8), size=(37, 53))
    return OccupancyGrid.from_states(states, 0.05, origin)


def test_round_trip(tmp_path: Path) -> None:
    g = _sample_grid()
    env = Environment(0.1, 3.5, (MagneticAnomaly(1.0, -2.0, 0.75, 0.2),))
    y, img = write_map(tmp_path / "out.yaml", g, environment=env)
    assert (y, img) == (tmp_path / "out.yaml", tmp_path / "out.pgm")
    m = read_map(y)
    np.testing.assert_array_equal(m.grid.states(), g.states())
    np.testing.assert_array_equal(m.grid.prob, g.prob)  # 0 / 1 / nan survive exactly
    assert m.grid.origin == g.origin and m.grid.resolution == g.resolution
    assert m.environment == env
    # the image is trinary map_saver style, top row = highest grid row
    pix = cv2.imread(str(img), cv2.IMREAD_UNCHANGED)
    assert set(np.unique(pix).tolist()) <= {0, 205, 254}
    assert pix[0, 0] == {FREE: 254, OCCUPIED: 0, UNKNOWN: 205}[int(g.states()[-1, 0])]
    # reading, writing, reading again is a fixed point, byte for byte
    write_map(tmp_path / "again.yaml", m.grid, image_name="out.pgm", environment=m.environment)
    assert (tmp_path / "again.yaml").read_text() == y.read_text()


def test_round_trip_png_and_tiny_floats(tmp_path: Path) -> None:
    g = _sample_grid(origin=(1e-7, -3e6, -2.5e-9))  # '1e-07' is a string to YAML 1.1
    y, img = write_map(tmp_path / "p.yaml", g, image_name="p.png")
    assert img.suffix == ".png"
    doc = yaml.safe_load(y.read_text())  # plain PyYAML reads every number as a float
    assert all(isinstance(v, float) for v in doc["origin"])
    m = read_map(y)
    assert m.grid.origin == g.origin
    np.testing.assert_array_equal(m.grid.states(), g.states())


def test_write_uses_safe_thresholds(tmp_path: Path) -> None:
    g = _sample_grid()
    g.free_thresh, g.occupied_thresh = 0.3, 0.9  # 205 (occ 0.196) would read back as free
    m = read_map(write_map(tmp_path / "t.yaml", g)[0])
    assert (m.grid.occupied_thresh, m.grid.free_thresh) == (0.65, 0.196)
    np.testing.assert_array_equal(m.grid.states(), g.states())


def test_write_is_all_or_nothing(tmp_path: Path, monkeypatch) -> None:
    g = _sample_grid()
    write_map(tmp_path / "m.yaml", g)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    calls = {"n": 0}
    real = mio._write_temp

    def failing(final: Path, payload: bytes) -> str:
        calls["n"] += 1
        if calls["n"] == 2:  # the YAML, after the image temp file was written
            raise OSError("disk full")
        return real(final, payload)

    monkeypatch.setattr(mio, "_write_temp", failing)
    with pytest.raises(OSError, match="disk full"):
        write_map(tmp_path / "m.yaml", OccupancyGrid.from_states(np.zeros((3, 3)), 0.1))
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert after == before  # old map intact, no temporary files left
    calls["n"] = 0
    with pytest.raises(OSError, match="disk full"):
        write_map(tmp_path / "new.yaml", g)  # a new map: neither file appears
    assert sorted(os.listdir(tmp_path)) == sorted(before)


# ---------------------------------------------------------------------------------- properties
_num = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(-3, 3),
    st.sampled_from(["0.5", "abc", None, True, [1.0]]),
)


@st.composite
def yaml_fields(draw):
    """Mostly valid map YAML fields; each field is corrupted (or dropped) one time in eight."""
    lo, hi = sorted(draw(st.lists(st.floats(0.0, 1.0), min_size=2, max_size=2)))
    valid = {
        "image": "m.pgm",
        "resolution": draw(st.floats(1e-3, 10.0)),
        "origin": draw(st.lists(st.floats(-1e6, 1e6), min_size=3, max_size=3)),
        "negate": draw(st.sampled_from([0, 1, True, False])),
        "occupied_thresh": hi,
        "free_thresh": lo,
        "mode": draw(st.sampled_from(["trinary", "scale", "raw"])),
    }
    bad = {
        "image": st.sampled_from(["none.pgm", 5, "", None]),
        "resolution": st.one_of(_num, st.floats(-10.0, 0.0)),
        "origin": st.one_of(st.lists(_num, min_size=0, max_size=4), _num),
        "negate": st.sampled_from([2, "yes", -1, 0.5]),
        "occupied_thresh": st.one_of(_num, st.floats(-0.2, 1.2)),
        "free_thresh": st.one_of(_num, st.floats(-0.2, 1.2)),
        "mode": st.sampled_from(["bogus", 3, "Trinary"]),
    }
    doc = {}
    for key, val in valid.items():
        roll = draw(st.integers(0, 15))
        if roll == 0:
            continue  # dropped
        doc[key] = draw(bad[key]) if roll == 1 else val
    return doc


@st.composite
def images(draw):
    h, w = draw(st.integers(1, 4)), draw(st.integers(1, 4))
    ch = draw(st.sampled_from([1, 3, 4]))
    depth = draw(st.sampled_from([np.uint8, np.uint16]))
    mx = np.iinfo(depth).max
    vals = draw(
        st.lists(
            st.one_of(st.integers(0, mx), st.sampled_from([0, mx, 205 * (mx // 255)])),
            min_size=h * w * ch,
            max_size=h * w * ch,
        )
    )
    arr = np.array(vals, dtype=depth).reshape((h, w) if ch == 1 else (h, w, ch))
    return arr


@settings(
    max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(doc=yaml_fields(), img=images())
def test_loader_property_valid_or_bad_input(tmp_path: Path, doc: dict, img: np.ndarray) -> None:
    """Random YAML fields and images: read_map either loads exactly what nav2 would, or
    raises BadInputError; never any other exception."""
    assert cv2.imwrite(str(tmp_path / "m.pgm"), img) if img.ndim == 2 else True
    if img.ndim == 3:  # PGM cannot hold colour: write a PNG under the same name
        ok, buf = cv2.imencode(".png", img)
        assert ok
        (tmp_path / "m.pgm").write_bytes(buf.tobytes())
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(doc))
    try:
        m = read_map(path)
    except BadInputError as exc:
        assert str(path) in str(exc)
        event(f"BadInputError: {exc.field}: {exc.message[:40]}")
        return
    event(f"loaded {m.mode}")
    assert m.grid.resolution == pytest.approx(float(doc["resolution"]))
    assert m.grid.origin == pytest.approx(tuple(float(v) for v in doc["origin"]))
    assert m.mode == doc.get("mode", "trinary")
    # compare with the independent transcription (cv2 gives BGR(A); averaging ignores order)
    rgb = img[..., [2, 1, 0, 3][: img.shape[2]]] if img.ndim == 3 else img
    ref = reference_nav2(
        rgb.astype(np.int64),
        int(np.iinfo(img.dtype).max),
        img.ndim == 3 and img.shape[2] == 4,
        m.mode,
        m.negate,
        m.grid.occupied_thresh,
        m.grid.free_thresh,
    )
    np.testing.assert_array_equal(m.data, ref)
    st_ = m.grid.states()
    if m.mode != "raw":
        np.testing.assert_array_equal(st_ == FREE, m.data == 0)
        np.testing.assert_array_equal(st_ == OCCUPIED, m.data == 100)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(blob=st.one_of(st.binary(max_size=200), st.text(max_size=200)))
def test_loader_property_arbitrary_yaml_text(tmp_path: Path, blob: bytes | str) -> None:
    path = tmp_path / "m.yaml"
    if isinstance(blob, str):
        path.write_text(blob, encoding="utf-8")
    else:
        path.write_bytes(blob)
    with pytest.raises(BadInputError):
        read_map(path)
