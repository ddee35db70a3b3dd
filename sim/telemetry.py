"""What a run publishes: one :class:`Frame` per telemetry tick, to the viewer and to the replay log.

The runner builds a Frame at the telemetry rate (default 10 Hz) and hands it to every
subscriber: the live viewer, and the :class:`ReplayWriter` that stores the run in
``RUNDIR/replay.npz`` for ``quadnav view RUNDIR``. Large, slowly changing things (the map)
travel as :class:`MapSnapshot` only when they change.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maps.errors import BadInputError
from maps.grid import OccupancyGrid


@dataclass(frozen=True, slots=True)
class Frame:
    """The state of a run at one telemetry tick (all in the world frame W unless noted)."""

    stamp: float  # [s] simulated time
    truth_position: np.ndarray  # (3,) true body position [m]
    truth_quaternion: np.ndarray  # (4,) true world_from_body [x, y, z, w]
    est_position: np.ndarray  # (3,) estimated body position [m]
    est_quaternion: np.ndarray  # (4,) estimated world_from_body [x, y, z, w]
    est_position_cov: np.ndarray  # (3, 3) covariance of est_position [m^2]
    rotor_speeds: np.ndarray  # (4,) true rotor speeds [rad/s]
    scan_points: np.ndarray  # (n, 3) current laser returns in W [m] (may be empty)
    setpoint: np.ndarray  # (3,) position reference [m]
    mode: str  # mission mode name, e.g. "takeoff", "explore", "land"
    battery_v: float  # [V] battery terminal voltage
    battery_remaining: float  # [-] state of charge in [0, 1]
    speed_mps: float  # [m/s] true horizontal speed
    ekf_healthy: bool  # overall estimator health
    gate_counts: dict = field(default_factory=dict)  # sensor -> (accepted, rejected)
    coverage: float = float("nan")  # [-] explored fraction (explore missions)
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (m, 3) planned path [m]
    frontiers: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (k, 2) goals [m]


@dataclass(frozen=True, slots=True)
class MapSnapshot:
    """The flight software's map at one stamp."""

    stamp: float  # [s]
    grid: OccupancyGrid


_SCALARS = ("stamp", "battery_v", "battery_remaining", "speed_mps", "coverage")
_VECTORS = (
    "truth_position",
    "truth_quaternion",
    "est_position",
    "est_quaternion",
    "est_position_cov",
    "rotor_speeds",
    "setpoint",
)
_RAGGED = ("scan_points", "path", "frontiers")
# the per-frame shape of each vector field, and the width of each ragged one's rows
_VECTOR_SHAPES = {"truth_position": (3,), "truth_quaternion": (4,), "est_position": (3,),
                  "est_quaternion": (4,), "est_position_cov": (3, 3), "rotor_speeds": (4,),
                  "setpoint": (3,)}  # fmt: skip
_RAGGED_WIDTH = {"scan_points": 3, "path": 3, "frontiers": 2}


class ReplayWriter:
    """Collects frames and map snapshots in memory-light arrays and writes ``replay.npz``.

    Fixed-size fields go into preallocated growing arrays; ragged ones (scan points, paths)
    are concatenated with offsets. Nothing per-tick is kept as a Python object. Map snapshots
    are kept as 8-bit probabilities (255 = unknown: what the viewer's texture shows), and at
    most ``max_maps`` of them: beyond that every other one is dropped and the interval
    between kept snapshots doubles, so a long flight's replay stays bounded.
    """

    def __init__(self, max_maps: int = 300) -> None:
        self.max_maps = max_maps
        self._map_interval_s = 0.0  # [s] minimum spacing of kept snapshots
        self._cols: dict[str, list[np.ndarray]] = {k: [] for k in _SCALARS + _VECTORS}
        self._ragged: dict[str, list[np.ndarray]] = {k: [] for k in _RAGGED}
        self._modes: list[str] = []
        self._health: list[bool] = []
        self._gates: list[str] = []
        self._maps: list[tuple[float, np.ndarray, np.ndarray]] = []  # stamp, uint8 grid, meta

    def publish(self, frame: Frame) -> None:
        """Record one frame."""
        for k in _SCALARS + _VECTORS:
            self._cols[k].append(np.asarray(getattr(frame, k), dtype=np.float32))
        for k in _RAGGED:
            self._ragged[k].append(np.asarray(getattr(frame, k), dtype=np.float32))
        self._modes.append(frame.mode)
        self._health.append(frame.ekf_healthy)
        self._gates.append(json.dumps(frame.gate_counts, sort_keys=True))

    def publish_map(self, snapshot: MapSnapshot) -> None:
        """Record a map snapshot (call only when the map changed)."""
        if self._maps and snapshot.stamp - self._maps[-1][0] < self._map_interval_s:
            return
        g = snapshot.grid
        p = g.prob
        q = np.where(np.isnan(p), 255, np.round(np.nan_to_num(p) * 254.0)).astype(np.uint8)
        self._maps.append((float(snapshot.stamp), q, np.array([g.resolution, *g.origin])))
        if len(self._maps) > self.max_maps:
            self._maps = self._maps[::2]
            self._map_interval_s = max(2.0 * self._map_interval_s, 1.0)

    def __len__(self) -> int:
        return len(self._modes)

    def write(self, path: Path) -> None:
        """Write everything recorded to ``path`` (an .npz file)."""
        out: dict[str, Any] = {}
        for k in _SCALARS + _VECTORS:
            out[k] = np.stack(self._cols[k]) if self._cols[k] else np.zeros((0,))
        for k in _RAGGED:
            parts = self._ragged[k]
            width = 3 if k != "frontiers" else 2
            parts = [p.reshape(-1, width) for p in parts]
            out[k] = np.concatenate(parts) if parts else np.zeros((0, width), np.float32)
            out[k + "_offsets"] = np.cumsum([0] + [len(p) for p in parts])
        out["mode"] = np.array(self._modes, dtype=str)
        out["ekf_healthy"] = np.array(self._health, dtype=bool)
        out["gate_counts"] = np.array(self._gates, dtype=str)
        out["map_stamps"] = np.array([m[0] for m in self._maps], dtype=float)
        for i, (_, q, meta) in enumerate(self._maps):
            out[f"map_{i}_p8"] = q
            out[f"map_{i}_meta"] = meta
        np.savez_compressed(path, **out)


class Replay:
    """A recorded run read back from ``replay.npz``: frames by index, maps by stamp."""

    def __init__(self, path: Path) -> None:
        if Path(path).is_file() and not zipfile.is_zipfile(path):
            # np.load would read it as a pickle and refuse it as "pickled data"
            raise BadInputError(str(path), "not a quadnav replay (not an .npz archive)")
        try:
            data = np.load(path, allow_pickle=False)
            self._d = {k: data[k] for k in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise BadInputError(str(path), f"not a readable quadnav replay ({exc})") from None
        if "stamp" not in self._d:
            raise BadInputError(str(path), "not a quadnav replay (no 'stamp' array)")
        odd = next((k for k, v in self._d.items() if not isinstance(v, np.ndarray)), None)
        if odd is not None:  # a member that is not an .npy array
            raise BadInputError(str(path), "not an array", odd)
        self._check(str(path))

    def _check(self, src: str) -> None:
        """BadInputError (``src``, the field) unless every frame field has one row per frame
        of its shape, the stamps are finite and never go back, the ragged fields' offsets
        cut their arrays, and each frame's gate counts are sensor -> (accepted, rejected)."""
        d = self._d
        stamps = d["stamp"]
        n = stamps.shape[0] if stamps.ndim == 1 else -1
        if n < 0 or not np.issubdtype(stamps.dtype, np.number) or not np.all(np.isfinite(stamps)):
            raise BadInputError(src, "frame stamps must be finite numbers, one per frame", "stamp")
        if np.any(np.diff(stamps) < 0):
            raise BadInputError(src, "frame stamps go backwards", "stamp")
        if n == 0:
            return  # maps only (the writer's empty fields have no row shape)
        shapes: dict[str, tuple[int, ...]] = {
            k: () for k in (*_SCALARS, "mode", "ekf_healthy", "gate_counts")
        }
        shapes.update(_VECTOR_SHAPES)
        for key, shape in shapes.items():
            if key not in d:
                raise BadInputError(src, "missing from the replay", key)
            if d[key].shape != (n, *shape):
                want = "x".join(str(v) for v in (n, *shape))
                raise BadInputError(src, f"shape {d[key].shape}, expected {want}", key)
        for key, width in _RAGGED_WIDTH.items():
            rows, off = d.get(key), d.get(key + "_offsets")
            if rows is None or off is None:
                raise BadInputError(src, "missing from the replay", key)
            if rows.ndim != 2 or rows.shape[1] != width:
                raise BadInputError(src, f"shape {rows.shape}, expected (m, {width})", key)
            if (
                off.shape != (n + 1,)
                or not np.issubdtype(off.dtype, np.integer)
                or off[0] != 0
                or off[-1] != rows.shape[0]
                or np.any(np.diff(off) < 0)
            ):
                raise BadInputError(src, "offsets do not cut the rows frame by frame",
                                    key + "_offsets")  # fmt: skip
        for i, text in enumerate(d["gate_counts"]):
            try:
                counts = json.loads(str(text))
                ok = isinstance(counts, dict) and all(
                    isinstance(v, list)
                    and len(v) == 2
                    and all(isinstance(c, int | float) and not isinstance(c, bool) for c in v)
                    for v in counts.values()
                )
            except ValueError:
                ok = False
            if not ok:
                raise BadInputError(src, f"frame {i}: not sensor -> [accepted, rejected]",
                                    "gate_counts")  # fmt: skip

    def __len__(self) -> int:
        return int(self._d["stamp"].shape[0])

    @property
    def stamps(self) -> np.ndarray:
        """(n,) frame stamps [s]."""
        return self._d["stamp"]

    def frame(self, i: int) -> Frame:
        """The i-th recorded frame."""
        d = self._d
        kw: dict[str, Any] = {k: float(d[k][i]) for k in _SCALARS}
        kw.update({k: d[k][i].astype(float) for k in _VECTORS})
        for k in _RAGGED:
            off = d[k + "_offsets"]
            kw[k] = d[k][off[i] : off[i + 1]].astype(float)
        return Frame(
            mode=str(d["mode"][i]),
            ekf_healthy=bool(d["ekf_healthy"][i]),
            gate_counts=json.loads(str(d["gate_counts"][i])),
            **kw,
        )

    def map_at(self, stamp: float) -> MapSnapshot | None:
        """The latest map snapshot at or before ``stamp`` [s], or None."""
        stamps = self._d["map_stamps"]
        idx = int(np.searchsorted(stamps, stamp, side="right")) - 1
        if idx < 0:
            return None
        meta = self._d[f"map_{idx}_meta"]
        if f"map_{idx}_p8" in self._d:
            q = self._d[f"map_{idx}_p8"]
            prob = np.where(q == 255, np.nan, q / np.float32(254.0)).astype(np.float32)
        else:  # replays written before 2026-12-13 hold float probabilities
            prob = self._d[f"map_{idx}_prob"]
        grid = OccupancyGrid(prob, float(meta[0]), (meta[1], meta[2], meta[3]))
        return MapSnapshot(float(stamps[idx]), grid)
