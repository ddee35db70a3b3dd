"""Replay log round trip: what the runner publishes is what the viewer reads back."""

from __future__ import annotations

import numpy as np
import pytest

from maps.errors import BadInputError
from maps.grid import OccupancyGrid
from sim.telemetry import Frame, MapSnapshot, Replay, ReplayWriter


def _frame(t: float, n_scan: int) -> Frame:
    return Frame(
        stamp=t,
        truth_position=np.array([t, 2 * t, 1.0]),
        truth_quaternion=np.array([0.0, 0.0, 0.0, 1.0]),
        est_position=np.array([t + 0.01, 2 * t, 1.0]),
        est_quaternion=np.array([0.0, 0.0, 0.0, 1.0]),
        est_position_cov=np.eye(3) * 1e-4,
        rotor_speeds=np.full(4, 400.0),
        scan_points=np.full((n_scan, 3), t),
        setpoint=np.array([1.0, 1.0, 1.0]),
        mode="explore",
        battery_v=11.7,
        battery_remaining=0.9,
        speed_mps=0.5,
        ekf_healthy=True,
        gate_counts={"scan": [10, 1]},
    )


def test_replay_round_trip(tmp_path):
    w = ReplayWriter()
    for i in range(5):
        w.publish(_frame(0.1 * i, n_scan=i))
    grid = OccupancyGrid(np.array([[0.0, 1.0], [np.nan, 0.0]]), 0.1, (1.0, 2.0, 0.5))
    w.publish_map(MapSnapshot(0.2, grid))
    w.write(tmp_path / "replay.npz")
    r = Replay(tmp_path / "replay.npz")
    assert len(r) == 5
    f3 = r.frame(3)
    assert f3.scan_points.shape == (3, 3)
    assert f3.stamp == pytest.approx(0.3)
    assert f3.gate_counts == {"scan": [10, 1]}
    assert r.map_at(0.1) is None
    snap = r.map_at(0.35)
    assert snap is not None and snap.grid.origin == pytest.approx((1.0, 2.0, 0.5))
    np.testing.assert_array_equal(np.isnan(snap.grid.prob), np.isnan(grid.prob))


def test_not_a_replay(tmp_path):
    p = tmp_path / "replay.npz"
    p.write_text("garbage")
    with pytest.raises(BadInputError, match="not a quadnav replay \\(not an .npz archive\\)"):
        Replay(p)
    np.save(p.with_suffix(".npy"), np.zeros(3))  # an array, but not an archive
    p.write_bytes(p.with_suffix(".npy").read_bytes())
    with pytest.raises(BadInputError, match="not an .npz archive"):
        Replay(p)


def _nan_one(a: np.ndarray) -> np.ndarray:
    a = a.astype(float)
    a[2] = np.nan
    return a


@pytest.mark.parametrize(
    ("field", "corrupt", "needle"),
    [
        ("stamp", _nan_one, "stamp: frame stamps must be finite"),
        ("stamp", lambda a: a[::-1], "stamp: frame stamps go backwards"),
        ("stamp", lambda a: np.append(a, 1.0), "battery_v: shape (5,), expected 6"),
        ("truth_position", lambda a: a[:, :2], "truth_position: shape (5, 2), expected 5x3"),
        ("est_position_cov", lambda a: a[:, :2, :2], "est_position_cov: shape"),
        ("scan_points", lambda a: a[:, :2], "scan_points: shape (10, 2), expected (m, 3)"),
        ("scan_points_offsets", lambda a: a + 1, "scan_points_offsets: offsets do not cut"),
        ("gate_counts", lambda a: np.array(["[1, 2]"] * 5), "gate_counts: frame 0"),
        ("mode", None, "mode: missing from the replay"),
    ],
)
def test_a_corrupt_replay_is_refused_naming_its_field(tmp_path, field, corrupt, needle):
    # each of these had started the viewer on wrong content, or failed in it (exit 1)
    w = ReplayWriter()
    for i in range(5):
        w.publish(_frame(0.1 * i, n_scan=i))
    w.write(tmp_path / "good.npz")
    data = dict(np.load(tmp_path / "good.npz"))
    if corrupt is None:
        del data[field]
    else:
        data[field] = corrupt(data[field])
    np.savez(tmp_path / "replay.npz", **data)
    with pytest.raises(BadInputError) as err:
        Replay(tmp_path / "replay.npz")
    assert needle in str(err.value)


def test_replay_maps_are_8_bit_and_bounded(tmp_path):
    w = ReplayWriter(max_maps=4)
    prob = np.array([[0.0, 0.3, 1.0], [np.nan, 0.5, 0.9]], np.float32)
    for i in range(20):  # 1 Hz snapshots for 20 s
        w.publish_map(MapSnapshot(float(i), OccupancyGrid(prob, 0.1)))
    w.write(tmp_path / "replay.npz")
    r = Replay(tmp_path / "replay.npz")
    stamps = r._d["map_stamps"]
    assert len(stamps) <= 4 and stamps[0] == 0.0 and stamps[-1] >= 12.0  # thinned, spans the run
    snap = r.map_at(19.5)
    assert snap is not None
    np.testing.assert_array_equal(np.isnan(snap.grid.prob), np.isnan(prob))
    np.testing.assert_allclose(snap.grid.prob[~np.isnan(prob)], prob[~np.isnan(prob)], atol=0.002)
