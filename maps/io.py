"""Read and write ROS map_server maps: a YAML file and an 8/16-bit PGM or PNG image.

The YAML keys are those of ROS map_server / nav2 map_server::

    image: office.pgm          # path relative to the YAML file, or absolute
    mode: trinary              # trinary (default) | scale | raw
    resolution: 0.05           # [m/cell]
    origin: [-1.0, -1.0, 0.0]  # world pose (x [m], y [m], yaw [rad]) of the lower-left pixel
    negate: 0                  # 1: white is occupied, black is free
    occupied_thresh: 0.65      # occ > this -> occupied
    free_thresh: 0.196         # occ < this -> free
    quadnav: {...}             # optional, see maps.environment (other tools ignore it)

Pixel classification follows nav2's ``map_io.cpp`` (ROS 2; ROS 1 ``image_loader.cpp`` agrees
on trinary maps). For each pixel, ``shade`` in [0, 1] is the mean of its colour channels divided
by the image's maximum value (255, 65535 or a PGM's maxval); in trinary mode an alpha channel is
averaged in with the colours (so a transparent white pixel has shade 0.75). Then
``occ = 1 - shade`` (``occ = shade`` with ``negate: 1``) and

- trinary: occupied (100) if ``occ > occupied_thresh``, free (0) if ``occ < free_thresh``,
  unknown (-1) otherwise;
- scale: unknown if the pixel is not fully opaque, else occupied / free as above, else
  ``rint(100 (occ - free_thresh) / (occupied_thresh - free_thresh))``;
- raw: ``round(255 shade)`` is the value itself if it lies in 0..100, else unknown; ``negate``
  is not applied (as nav2 does; ROS 1 applied it). quadnav's grid takes value / 100 as the
  occupancy and applies the YAML's thresholds to it (nav2 publishes the value and leaves the
  decision to its consumers), so a raw map's walls need not be exactly 100.

The image's top row is the map's highest-y row: grid row 0 is the image's bottom row.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from maps.environment import Environment, MagneticAnomaly
from maps.errors import BadInputError
from maps.grid import OccupancyGrid

MODES = ("trinary", "scale", "raw")  # map_server's load modes

PIXEL_OCCUPIED = 0  # trinary image value of an occupied cell (map_saver)
PIXEL_FREE = 254  # trinary image value of a free cell
PIXEL_UNKNOWN = 205  # trinary image value of an unknown cell

DEFAULT_OCCUPIED_THRESH = 0.65  # map_saver default
DEFAULT_FREE_THRESH = 0.196  # map_saver (ROS 1) default; 205 reads back as unknown

_MAX_YAML_BYTES = 1 << 20  # a map YAML is a few hundred bytes; refuse anything huge [B]
_MAX_IMAGE_BYTES = 1 << 30  # [B] a map image file; /dev/zero as the image read until the
# memory ran out
_MAX_IMAGE_CELLS = 100_000_000  # [-] 10 000 x 10 000 cells (500 m square at 5 cm); each cell
# takes tens of bytes in the planner's and the scorer's fields
# [m/cell] resolutions a map may have (1e-300 and 1e300 passed, and broke the plots); and the
# farthest origin [m] (1e308 passed `map check` and broke `map show`)
_MIN_RESOLUTION_M, _MAX_RESOLUTION_M = 1e-3, 100.0
_MAX_ORIGIN_M = 1e7


@dataclass
class MapFile:
    """A map as loaded from disk.

    Attributes
    ----------
    grid
        The occupancy grid (row 0 = image bottom row, origin and thresholds from the YAML).
        trinary: prob 0 / 1 / nan; scale: the intermediate probability ``occ`` (nan where
        unknown); raw: value / 100 (nan where unknown).
    yaml_path, image_path
        Resolved paths of the YAML file and its image.
    mode
        "trinary", "scale" or "raw".
    negate
        Whether ``negate: 1`` was set.
    environment
        Floor/ceiling heights and magnetic anomalies from the optional ``quadnav:`` key
        (defaults when absent).
    data
        (H, W) int8 the ``nav_msgs/OccupancyGrid`` values map_server would publish (-1 unknown,
        0..100), row 0 = image bottom row.
    """

    grid: OccupancyGrid
    yaml_path: Path
    image_path: Path
    mode: str = "trinary"
    negate: bool = False
    environment: Environment = field(default_factory=Environment)
    data: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int8))

    def fractions(self) -> dict[str, float]:
        """Fractions of cells that are free, occupied and unknown as quadnav plans and
        simulates with them (``grid.states()``): in trinary and scale mode map_server's 0, 100
        and the rest; in raw mode the YAML's thresholds on value / 100. Measured cause: a raw
        map whose walls were 70 checked as "occupied 0.0 %" while every flight on it took
        them for walls."""
        states = self.grid.states()
        n = states.size
        free = int(np.count_nonzero(states == 0))
        occ = int(np.count_nonzero(states == 100))
        return {"free": free / n, "occupied": occ / n, "unknown": (n - free - occ) / n}


# ---------------------------------------------------------------------------------- reading
def read_map(path: str | os.PathLike) -> MapFile:
    """Load a map_server map (YAML + image).

    Parameters
    ----------
    path
        The map's YAML file.

    Raises
    ------
    BadInputError
        For anything wrong with the YAML or the image, naming the file and the field.
    """
    yaml_path = Path(path)
    doc = _load_yaml_mapping(yaml_path)
    src = str(yaml_path)

    image_rel = doc.get("image")
    if image_rel is None:
        raise BadInputError(src, "missing key; give the image file name", "image")
    if not isinstance(image_rel, str) or not image_rel.strip():
        raise BadInputError(src, f"must be a file name, got {image_rel!r}", "image")
    image_path = Path(image_rel)
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path

    resolution = _number(doc, "resolution", src)
    if not _MIN_RESOLUTION_M <= resolution <= _MAX_RESOLUTION_M:
        lo, hi = _MIN_RESOLUTION_M, _MAX_RESOLUTION_M
        raise BadInputError(src, f"must lie in [{lo:g}, {hi:g}] m/cell, got {resolution:g}",
                            "resolution")  # fmt: skip
    origin = _origin(doc, src)
    occupied_thresh = _number(doc, "occupied_thresh", src)
    free_thresh = _number(doc, "free_thresh", src)
    for key, val in (("occupied_thresh", occupied_thresh), ("free_thresh", free_thresh)):
        if not 0.0 <= val <= 1.0:
            raise BadInputError(src, f"must lie in [0, 1], got {val}", key)
    if not free_thresh < occupied_thresh:
        raise BadInputError(
            src,
            f"free_thresh {free_thresh} must be smaller than occupied_thresh {occupied_thresh}",
            "free_thresh",
        )
    mode = doc.get("mode", "trinary")
    if mode not in MODES:
        raise BadInputError(src, f"must be one of {', '.join(MODES)}, got {mode!r}", "mode")
    negate = _negate(doc, src)
    environment = parse_environment(doc.get("quadnav"), src)

    image = _read_image(image_path, src)
    shade, alpha_mean, opaque = _shade(image)
    data, prob = classify(shade, alpha_mean, opaque, mode, negate, occupied_thresh, free_thresh)
    # image row 0 is the top (highest y): flip so that grid row 0 is the origin row
    data = np.ascontiguousarray(data[::-1])
    prob = np.ascontiguousarray(prob[::-1])
    grid = OccupancyGrid(prob, resolution, origin, occupied_thresh, free_thresh)
    return MapFile(grid, yaml_path, image_path, mode, negate, environment, data)


def classify(
    shade: np.ndarray,
    shade_with_alpha: np.ndarray,
    opaque: np.ndarray,
    mode: str,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Classify image pixels as nav2 map_server does.

    Parameters
    ----------
    shade
        (H, W) float64 mean of the colour channels / max value, in [0, 1].
    shade_with_alpha
        (H, W) float64 mean of colour and alpha channels / max value (= ``shade`` without
        alpha); used in trinary mode.
    opaque
        (H, W) bool, True where the pixel is fully opaque (all True without alpha).
    mode, negate, occupied_thresh, free_thresh
        The YAML fields.

    Returns
    -------
    data
        (H, W) int8 map_server values: -1 unknown, 0..100.
    prob
        (H, W) float32 occupancy probability for :class:`OccupancyGrid` (nan = unknown),
        consistent with ``data``: ``OccupancyGrid.states()`` is FREE exactly where data is 0 and
        OCCUPIED exactly where data is 100 (trinary and scale modes).
    """
    if mode == "raw":
        value = np.round(shade * 255.0)
        known = (value >= 0) & (value <= 100)
        data = np.where(known, value, -1).astype(np.int8)
        prob = np.where(known, value / 100.0, np.nan).astype(np.float32)
        return data, prob

    s = shade_with_alpha if mode == "trinary" else shade
    occ = s if negate else 1.0 - s
    is_occ = occupied_thresh < occ  # strict, as map_server
    is_free = (occ < free_thresh) & ~is_occ
    if mode == "trinary":
        data = np.full(occ.shape, -1, dtype=np.int8)
        data[is_free] = 0
        data[is_occ] = 100
        prob = np.full(occ.shape, np.nan, dtype=np.float32)
        prob[is_free] = 0.0
        prob[is_occ] = 1.0
        return data, prob

    # scale
    ratio = (occ - free_thresh) / (occupied_thresh - free_thresh)
    value = np.where(is_occ, 100.0, np.where(is_free, 0.0, np.rint(ratio * 100.0)))
    data = np.where(opaque, value, -1.0).astype(np.int8)
    prob = np.where(opaque, occ, np.nan).astype(np.float32)
    # keep prob's classification identical to data's where rint() reaches 0 or 100 and where
    # float32 rounding would put a value on the other side of a threshold
    lo, _, mid_lo, _ = _f32_neighbours(free_thresh)
    _, mid_hi, _, hi = _f32_neighbours(occupied_thresh)
    mid = (data > 0) & (data < 100)
    prob[data == 0] = np.minimum(prob[data == 0], lo)
    prob[data == 100] = np.maximum(prob[data == 100], hi)
    prob[mid] = np.clip(prob[mid], mid_lo, max(mid_lo, mid_hi))
    return data, prob


def _f32_neighbours(t: float) -> tuple[np.float32, np.float32, np.float32, np.float32]:
    """The float32 values (largest < t, largest <= t, smallest >= t, smallest > t), compared
    with ``t`` in float64 as ``OccupancyGrid.states()`` does."""
    f = np.float32(t)
    down, up = np.float32(-np.inf), np.float32(np.inf)
    le = f if float(f) <= t else np.nextafter(f, down)
    ge = f if float(f) >= t else np.nextafter(f, up)
    lt = le if float(le) < t else np.nextafter(le, down)
    gt = ge if float(ge) > t else np.nextafter(ge, up)
    return lt, le, ge, gt


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a mapping that gives one key twice (PyYAML keeps the
    last silently: ``image:`` twice read the second image without a word)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _describe_yaml_error(exc: yaml.YAMLError) -> tuple[str, str | None]:
    """(what is wrong, "line N" or None) of a PyYAML error, for a one-line message."""
    mark = getattr(exc, "problem_mark", None)
    where = f"line {mark.line + 1}" if mark is not None else None
    problem = getattr(exc, "problem", None) or type(exc).__name__
    if mark is not None and _indented_by_tab(mark.buffer, mark.line):
        problem = "a tab indents the line (YAML indents with spaces)"
    return problem, where


def _indented_by_tab(buffer: str | None, line: int) -> bool:
    """True when line ``line`` (0-based) of ``buffer`` has a tab in its indentation."""
    if not buffer:
        return False
    lines = buffer.split("\n")
    text = lines[line] if line < len(lines) else ""
    return "\t" in text[: len(text) - len(text.lstrip(" \t"))]


def _tabs_to_spaces(line: str) -> str:
    """``line`` with each tab after its indentation and outside quoted scalars made a space
    (a quote opens a scalar only where one can start: ``it's`` in a plain scalar does not)."""
    body = line.lstrip(" \t")
    out = [line[: len(line) - len(body)]]
    quote, escaped, prev = "", False, ""  # prev: the last non-blank character outside quotes
    for ch in body:
        if quote:
            quote = "" if ch == quote and not escaped else quote
            escaped = quote == '"' and ch == "\\" and not escaped
        elif ch in "'\"" and prev in ("", ":", "[", "{", ",", "-", "?"):
            quote = ch
        elif ch not in " \t":
            prev = ch
        out.append(" " if ch == "\t" and not quote else ch)
    return "".join(out)


def safe_load_unique(text: str) -> Any:
    """``yaml.safe_load`` that raises ``yaml.YAMLError`` (with the line) on a duplicate key;
    for every YAML file a user writes (maps, configs, vehicle profiles).

    A tab that separates tokens (``resolution:<TAB>0.05``) is read as a space, as ROS's
    yaml-cpp reads it; PyYAML refuses it. Only text PyYAML refuses is read that way, so a
    document PyYAML accepts is never changed. A tab in a line's indentation stays an error."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.scanner.ScannerError:
        if "\t" not in text:
            raise
        spaced = "\n".join(_tabs_to_spaces(line) for line in text.split("\n"))
        if spaced == text:
            raise
        # the error now is the document's own, with its tabs read as spaces (same lines)
        return yaml.load(spaced, Loader=_UniqueKeyLoader)  # noqa: S506


def parse_yaml(text: str, src: str, message: str = "YAML syntax error: {}") -> Any:
    """:func:`safe_load_unique` of a user's YAML file ``src``, every way it fails a one-line
    BadInputError: a YAML error as ``message.format(problem)`` with its line, and the plain
    Python errors PyYAML's constructors raise on odd scalars (``2001-02-30``) as such."""
    try:
        return safe_load_unique(text)
    except yaml.YAMLError as exc:
        problem, where = _describe_yaml_error(exc)
        raise BadInputError(src, message.format(problem), where) from None
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        raise BadInputError(src, f"YAML value error: {exc}") from None


def _load_yaml_mapping(path: Path) -> dict[str, Any]:
    """Read ``path`` as a YAML mapping, with one-line errors for every way that fails."""
    src = str(path)
    if path.is_dir():
        raise BadInputError(src, "is a directory, not a map YAML file")
    try:
        with open(path, "rb") as fh:
            raw = fh.read(_MAX_YAML_BYTES + 1)
    except FileNotFoundError:
        raise BadInputError(src, "no such file; pass a map YAML file") from None
    except OSError as exc:
        raise BadInputError(src, f"cannot read: {exc.strerror or exc}") from None
    if len(raw) > _MAX_YAML_BYTES:
        raise BadInputError(src, "too large for a map YAML file (is it the image?)")
    if b"\x00" in raw:
        raise BadInputError(src, "binary data, not a YAML file (pass the .yaml, not the image)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise BadInputError(
            src, "not UTF-8 text, not a YAML file (pass the .yaml, not the image)"
        ) from None
    doc = parse_yaml(text, src)
    if not isinstance(doc, dict):
        kind = "empty" if doc is None else type(doc).__name__
        raise BadInputError(src, f"must be a YAML mapping of map keys, got {kind}")
    return doc


def yaml_float(value: Any) -> float | None:
    """A finite float from a YAML number (or numeric string, as yaml-cpp accepts), else None."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        out = float(value)
    elif isinstance(value, str):
        try:
            out = float(value.strip())
        except ValueError:
            return None
    else:
        return None
    return out if math.isfinite(out) else None


def _number(doc: dict[str, Any], key: str, src: str) -> float:
    if key not in doc:
        raise BadInputError(src, "missing key", key)
    out = yaml_float(doc[key])
    if out is None:
        raise BadInputError(src, f"must be a finite number, got {doc[key]!r}", key)
    return out


def _origin(doc: dict[str, Any], src: str) -> tuple[float, float, float]:
    if "origin" not in doc:
        raise BadInputError(src, "missing key; give [x, y, yaw]", "origin")
    val = doc["origin"]
    if not isinstance(val, list | tuple) or len(val) != 3:
        raise BadInputError(src, f"must be a list of 3 numbers [x, y, yaw], got {val!r}", "origin")
    out = [yaml_float(v) for v in val]
    if any(v is None for v in out):
        raise BadInputError(src, f"must be 3 finite numbers [x, y, yaw], got {val!r}", "origin")
    if max(abs(out[0]), abs(out[1])) > _MAX_ORIGIN_M:  # type: ignore[arg-type]
        raise BadInputError(
            src, f"x and y must lie within +-{_MAX_ORIGIN_M:g} m, got {val!r}", "origin"
        )
    return (out[0], out[1], out[2])  # type: ignore[return-value]


def _negate(doc: dict[str, Any], src: str) -> bool:
    val = doc.get("negate", 0)  # map_server requires it; a missing negate means 0 here
    if isinstance(val, bool):
        return val
    if isinstance(val, int) and val in (0, 1):
        return bool(val)
    raise BadInputError(src, f"must be 0 or 1, got {val!r}", "negate")


def parse_environment(section: Any, src: str = "<map>") -> Environment:
    """Parse the optional ``quadnav:`` mapping of a map YAML into an :class:`Environment`.

    Raises
    ------
    BadInputError
        Naming ``quadnav.<key>`` for unknown keys, non-numbers, a ceiling not above the floor,
        or a malformed magnetic anomaly.
    """
    if section is None:
        return Environment()
    if not isinstance(section, dict):
        raise BadInputError(src, f"must be a mapping, got {type(section).__name__}", "quadnav")
    known = {"floor_z_m", "ceiling_z_m", "magnetic_anomalies"}
    for key in section:
        if key not in known:
            raise BadInputError(
                src, f"unknown key (known: {', '.join(sorted(known))})", f"quadnav.{key}"
            )
    defaults = Environment()
    vals = {}
    for key in ("floor_z_m", "ceiling_z_m"):
        if key in section:
            v = yaml_float(section[key])
            if v is None:
                raise BadInputError(
                    src, f"must be a finite number [m], got {section[key]!r}", f"quadnav.{key}"
                )
            vals[key] = v
        else:
            vals[key] = getattr(defaults, key)
    if not vals["ceiling_z_m"] > vals["floor_z_m"]:
        raise BadInputError(
            src,
            f"ceiling {vals['ceiling_z_m']} m must be above the floor {vals['floor_z_m']} m",
            "quadnav.ceiling_z_m",
        )
    raw_anoms = section.get("magnetic_anomalies", [])
    if raw_anoms is None:
        raw_anoms = []
    if not isinstance(raw_anoms, list):
        raise BadInputError(src, "must be a list of mappings", "quadnav.magnetic_anomalies")
    anoms = []
    akeys = ("x", "y", "radius_m", "heading_offset_rad")
    for i, a in enumerate(raw_anoms):
        where = f"quadnav.magnetic_anomalies[{i}]"
        if not isinstance(a, dict):
            raise BadInputError(src, f"must be a mapping with keys {', '.join(akeys)}", where)
        for key in a:
            if key not in akeys:
                raise BadInputError(
                    src, f"unknown key (known: {', '.join(akeys)})", f"{where}.{key}"
                )
        nums = {}
        for key in akeys:
            if key not in a:
                raise BadInputError(src, "missing key", f"{where}.{key}")
            v = yaml_float(a[key])
            if v is None:
                raise BadInputError(
                    src, f"must be a finite number, got {a[key]!r}", f"{where}.{key}"
                )
            nums[key] = v
        if not nums["radius_m"] > 0:
            raise BadInputError(
                src, f"must be > 0 [m], got {nums['radius_m']}", f"{where}.radius_m"
            )
        anoms.append(MagneticAnomaly(**nums))
    return Environment(vals["floor_z_m"], vals["ceiling_z_m"], tuple(anoms))


def _pnm_maxval(raw: bytes) -> int | None:
    """The maxval of a PGM/PPM (P2, P3, P5, P6) header, or None for other formats."""
    if len(raw) < 2 or raw[:1] != b"P" or raw[1:2] not in (b"2", b"3", b"5", b"6"):
        return None
    tokens: list[bytes] = []
    i = 2
    n = len(raw)
    while len(tokens) < 3 and i < n:
        c = raw[i : i + 1]
        if c == b"#":
            while i < n and raw[i : i + 1] not in (b"\n", b"\r"):
                i += 1
        elif c.isspace():
            i += 1
        else:
            j = i
            while j < n and not raw[j : j + 1].isspace() and raw[j : j + 1] != b"#":
                j += 1
            tokens.append(raw[i:j])
            i = j
    if len(tokens) < 3 or not tokens[2].isdigit():
        return None
    return int(tokens[2]) or None


def _decode_quietly(raw: bytes) -> np.ndarray | None:
    """``cv2.imdecode`` (IMREAD_UNCHANGED) of the file's bytes, None when it cannot decode
    them, with OpenCV's own logging off meanwhile: a truncated image makes the decoder print
    an error line of its own, and the user is to see quadnav's one line only."""
    log = cv2.utils.logging
    level = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_SILENT)
    try:
        return cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    finally:
        log.setLogLevel(level)


def _read_image(path: Path, src: str) -> np.ndarray:
    """Decode the map image with cv2 (IMREAD_UNCHANGED).

    Returns
    -------
    (H, W) or (H, W, C) uint8 or uint16 array (C = 3 BGR or 4 BGRA). A PGM/PPM maxval other
    than the dtype's maximum is rescaled to it, so that value / dtype max is the brightness
    (cv2 returns raw samples; map_server's GraphicsMagick scales by maxval).
    """
    try:
        if path.exists() and not (path.is_file() or path.is_dir()):
            raise BadInputError(src, f"image {path} is not a regular file", "image")
        if path.is_file() and path.stat().st_size > _MAX_IMAGE_BYTES:
            raise BadInputError(
                src, f"image {path} is larger than {_MAX_IMAGE_BYTES >> 30} GiB", "image"
            )
        raw = path.read_bytes()
    except FileNotFoundError:
        raise BadInputError(src, f"image file {path} does not exist", "image") from None
    except IsADirectoryError:
        raise BadInputError(src, f"image {path} is a directory", "image") from None
    except OSError as exc:
        raise BadInputError(
            src, f"cannot read image {path}: {exc.strerror or exc}", "image"
        ) from None
    if not raw:
        raise BadInputError(src, f"image file {path} is empty (0 bytes)", "image")
    img = _decode_quietly(raw)
    if img is None:
        raise BadInputError(
            src, f"cannot decode image {path} (use an 8- or 16-bit PGM or PNG)", "image"
        )
    if img.size == 0 or img.shape[0] == 0 or img.shape[1] == 0:
        raise BadInputError(src, f"image {path} has no pixels", "image")
    if img.shape[0] * img.shape[1] > _MAX_IMAGE_CELLS:
        raise BadInputError(
            src, f"image {path} has {img.shape[1]} x {img.shape[0]} pixels, more than the "
            f"{_MAX_IMAGE_CELLS:,} cells a map may have", "image",
        )  # fmt: skip
    if img.dtype not in (np.uint8, np.uint16):
        raise BadInputError(src, f"image {path} has {img.dtype} pixels; use 8- or 16-bit", "image")
    maxval = _pnm_maxval(raw)
    full = 255 if img.dtype == np.uint8 else 65535
    if maxval is not None and maxval != full:
        # cv2 returns a PGM's raw samples; map_server (GraphicsMagick) scales by maxval
        img = np.round(np.minimum(img.astype(np.float64), maxval) * (full / maxval)).astype(
            img.dtype
        )
    return img


def _shade(img: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Brightness of each pixel in [0, 1].

    Parameters
    ----------
    img
        (H, W) grey, (H, W, 2) grey+alpha, (H, W, 3) BGR or (H, W, 4) BGRA; uint8 or uint16.

    Returns
    -------
    shade
        (H, W) float64 mean of the colour channels / max value.
    shade_with_alpha
        (H, W) float64 mean of the colour channels and alpha / max value (nav2 trinary mode
        averages alpha in with R, G, B; a grey+alpha pixel counts its grey three times).
    opaque
        (H, W) bool, alpha at its maximum (True without alpha).
    """
    full = 255.0 if img.dtype == np.uint8 else 65535.0
    x = img.astype(np.float64)
    if x.ndim == 2:
        s = x / full
        return s, s, np.ones(s.shape, dtype=bool)
    c = x.shape[2]
    if c == 1:
        s = x[..., 0] / full
        return s, s, np.ones(s.shape, dtype=bool)
    if c == 3:
        s = x.mean(axis=2) / full
        return s, s, np.ones(s.shape, dtype=bool)
    if c == 2:
        rgb = np.repeat(x[..., :1], 3, axis=2)
    else:
        rgb = x[..., :3]
    alpha = x[..., -1]
    shade = rgb.sum(axis=2) / 3.0 / full
    shade_a = (rgb.sum(axis=2) + alpha) / 4.0 / full
    return shade, shade_a, alpha == full


# ---------------------------------------------------------------------------------- writing
def _fmt_float(v: float) -> str:
    """A float as YAML 1.1 (PyYAML) reads back exactly: always with a '.', signed exponent."""
    s = repr(float(v))
    if "e" in s:
        mant, exp = s.split("e")
        if "." not in mant:
            mant += ".0"
        if exp[0] not in "+-":
            exp = "+" + exp
        s = f"{mant}e{exp}"
    elif "." not in s:
        s += ".0"
    return s


def map_yaml_text(
    image_name: str,
    resolution: float,
    origin: tuple[float, float, float],
    occupied_thresh: float,
    free_thresh: float,
    environment: Environment | None = None,
    mode: str = "trinary",
) -> str:
    """The YAML text of a trinary map_server map (deterministic, exact float round trip)."""
    if any(c in image_name for c in ":#\n'\"") or image_name != image_name.strip():
        raise BadInputError("image_name", f"cannot be written into YAML plainly: {image_name!r}")
    ox, oy, oyaw = origin
    lines = [
        f"image: {image_name}",
        f"mode: {mode}",
        f"resolution: {_fmt_float(resolution)}",
        f"origin: [{_fmt_float(ox)}, {_fmt_float(oy)}, {_fmt_float(oyaw)}]",
        "negate: 0",
        f"occupied_thresh: {_fmt_float(occupied_thresh)}",
        f"free_thresh: {_fmt_float(free_thresh)}",
    ]
    if environment is not None:
        lines += [
            "quadnav:",
            f"  floor_z_m: {_fmt_float(environment.floor_z_m)}",
            f"  ceiling_z_m: {_fmt_float(environment.ceiling_z_m)}",
        ]
        if environment.magnetic_anomalies:
            lines.append("  magnetic_anomalies:")
            for a in environment.magnetic_anomalies:
                lines.append(
                    f"    - {{x: {_fmt_float(a.x)}, y: {_fmt_float(a.y)}, "
                    f"radius_m: {_fmt_float(a.radius_m)}, "
                    f"heading_offset_rad: {_fmt_float(a.heading_offset_rad)}}}"
                )
        else:
            lines.append("  magnetic_anomalies: []")
    return "\n".join(lines) + "\n"


def trinary_image(grid: OccupancyGrid) -> np.ndarray:
    """(H, W) uint8 trinary image of ``grid`` (0 occupied, 254 free, 205 unknown), top row =
    highest grid row, as map_saver writes it."""
    states = grid.states()
    img = np.full(states.shape, PIXEL_UNKNOWN, dtype=np.uint8)
    img[states == 0] = PIXEL_FREE
    img[states == 100] = PIXEL_OCCUPIED
    return np.ascontiguousarray(img[::-1])


def _trinary_safe_thresholds(grid: OccupancyGrid) -> tuple[float, float]:
    """The grid's thresholds if they read 0 / 205 / 254 back as occupied / unknown / free,
    else map_saver's defaults."""
    occ, free = grid.occupied_thresh, grid.free_thresh
    p_free, p_unknown = (255 - PIXEL_FREE) / 255.0, (255 - PIXEL_UNKNOWN) / 255.0
    if p_free < free <= p_unknown <= occ < 1.0:
        return occ, free
    return DEFAULT_OCCUPIED_THRESH, DEFAULT_FREE_THRESH


def write_map(
    path_yaml: str | os.PathLike,
    grid: OccupancyGrid,
    image_name: str | None = None,
    environment: Environment | None = None,
) -> tuple[Path, Path]:
    """Write ``grid`` as a trinary map_server map: YAML + image, both whole or neither.

    Parameters
    ----------
    path_yaml
        The YAML file to write.
    grid
        The grid; cells are written by ``grid.states()`` (0 occupied, 254 free, 205 unknown).
    image_name
        Image file name next to the YAML (``.pgm`` or ``.png``); default ``<yaml stem>.pgm``.
    environment
        Written as the ``quadnav:`` section when given.

    Returns
    -------
    (yaml_path, image_path)

    Notes
    -----
    Both files are written to temporary names in their directory and moved into place with
    ``os.replace``, the image first, so a reader never sees a YAML whose image is missing or
    partial. The thresholds written are the grid's if 0/205/254 classify back correctly under
    them, else 0.65 / 0.196.
    """
    yaml_path = Path(path_yaml)
    if image_name is None:
        image_name = yaml_path.stem + ".pgm"
    image_path = yaml_path.parent / image_name
    ext = image_path.suffix.lower()
    if ext not in (".pgm", ".png"):
        raise BadInputError(str(image_path), "map images must be .pgm or .png", "image")
    occ, free = _trinary_safe_thresholds(grid)
    text = map_yaml_text(image_name, grid.resolution, grid.origin, occ, free, environment)
    ok, buf = cv2.imencode(ext, trinary_image(grid))
    if not ok:  # pragma: no cover - cv2 always encodes uint8 grey as pgm/png
        raise OSError(f"cv2 could not encode {image_path}")
    image_path.parent.mkdir(parents=True, exist_ok=True)
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    tmp_img = _write_temp(image_path, buf.tobytes())
    tmp_yaml = None
    try:
        tmp_yaml = _write_temp(yaml_path, text.encode("utf-8"))
        os.replace(tmp_img, image_path)
        os.replace(tmp_yaml, yaml_path)
    finally:
        for tmp in (tmp_img, tmp_yaml):
            if tmp is not None:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(tmp)
    return yaml_path, image_path


def _write_temp(final: Path, payload: bytes) -> str:
    """Write ``payload`` to a new temporary file beside ``final`` and return its name."""
    fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.partial-", dir=final.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, usual_file_mode())  # mkstemp creates 0600 files
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return tmp


def usual_file_mode() -> int:
    """The permissions a plain ``open()`` would give a new file under the process umask
    (0o644 under the usual 022), for files first written under a temporary name."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask
