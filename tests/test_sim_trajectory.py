"""TUM I/O and ATE against known answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from maps.errors import BadInputError
from sim.trajectory import Trajectory, ate_at_stamps, read_tum, trajectory_error, write_tum


def _circle(n: int = 200) -> Trajectory:
    t = np.linspace(0.0, 20.0, n)
    pos = np.column_stack([np.cos(t / 3), np.sin(t / 3), 1.0 + 0.1 * t])
    quat = Rotation.from_euler("z", (t / 3 + np.pi / 2)[:, None]).as_quat()
    return Trajectory(t, pos, quat)


def test_tum_round_trip(tmp_path):
    traj = _circle()
    write_tum(tmp_path / "a.tum", traj)
    back = read_tum(tmp_path / "a.tum")
    np.testing.assert_allclose(back.position, traj.position, atol=1e-6)
    np.testing.assert_allclose(back.quaternion, traj.quaternion, atol=1e-6)


def test_known_offset_gives_known_ate():
    ref = _circle()
    est = Trajectory(ref.t, ref.position + [0.03, 0.04, 0.02], ref.quaternion)
    err = trajectory_error(ref, est)
    assert err.ate_rmse_m == pytest.approx(0.05, abs=1e-9)
    assert err.z_rmse_m == pytest.approx(0.02, abs=1e-9)
    assert err.yaw_rmse_deg == pytest.approx(0.0, abs=1e-9)


def test_ate_at_stamps_interpolates_the_reference():
    # a straight line at 1 m/s: at t = 0.5, 2.25 the truth is at x = 0.5, 2.25
    t = np.arange(0.0, 5.0, 1.0)
    ref = Trajectory(
        t, np.column_stack([t, np.zeros(5), np.ones(5)]), np.tile([0, 0, 0, 1.0], (5, 1))
    )
    est = np.array([[0.5 + 0.03, 0.04], [2.25, -0.05], [7.0, 9.0]])  # the last after the span
    assert ate_at_stamps(ref, np.array([0.5, 2.25, 6.0]), est) == pytest.approx(0.05)
    assert np.isnan(ate_at_stamps(ref, np.array([-1.0]), est[:1]))


def test_alignment_removes_a_rigid_transform():
    ref = _circle()
    yaw = 0.4
    c, s = np.cos(yaw), np.sin(yaw)
    xy = ref.position[:, :2] @ np.array([[c, -s], [s, c]]).T + [2.0, -1.0]
    q = (Rotation.from_euler("z", yaw) * Rotation.from_quat(ref.quaternion)).as_quat()
    est = Trajectory(ref.t, np.column_stack([xy, ref.position[:, 2]]), q)
    assert trajectory_error(ref, est).ate_rmse_m > 1.0
    aligned = trajectory_error(ref, est, align=True)
    assert aligned.ate_rmse_m < 1e-9
    assert aligned.yaw_rmse_deg < 1e-6


def test_malformed_tum_names_the_line(tmp_path):
    bad = tmp_path / "bad.tum"
    bad.write_text("# header\n0 1 2 3 0 0 0 1\n1 2 3\n")
    with pytest.raises(BadInputError, match="line 3"):
        read_tum(bad)


def test_ate_at_stamps_keeps_poses_at_both_ends_of_the_reference() -> None:
    """The straight line at 1 m/s of test_ate_at_stamps_interpolates_the_reference, t in
    [0, 4] s: poses stamped exactly at its first and last stamps are inside its span (the
    truth there is the reference's own end poses, x = 0 and x = 4), errors (0.03, 0.04) and
    (0.0, 0.05): RMSE 0.05 m; the last pose alone is 0.05 m too, not nan."""
    t = np.arange(0.0, 5.0, 1.0)
    ref = Trajectory(
        t, np.column_stack([t, np.zeros(5), np.ones(5)]), np.tile([0, 0, 0, 1.0], (5, 1))
    )
    est = np.array([[0.03, 0.04], [4.0, 0.05]])
    assert ate_at_stamps(ref, np.array([0.0, 4.0]), est) == pytest.approx(0.05)
    assert ate_at_stamps(ref, np.array([4.0]), est[1:]) == pytest.approx(0.05)
