"""Pose graph: loop closure removes an injected drift; analytic Jacobian; robust loss."""

from __future__ import annotations

import numpy as np
import pytest

from nav.slam.carmen import CarmenLog
from nav.slam.matcher import raycast_occupied, synthetic_room
from nav.slam.offline import SlamConfig, SubmapSlam, scan_points
from nav.slam.posegraph import PoseGraph, compose, relative_pose


def _square(n_side: int = 10, side_m: float = 8.0) -> np.ndarray:
    """(4 n_side, 3) poses around a square, heading along the path."""
    poses = []
    for k in range(4):
        yaw = k * np.pi / 2
        start = np.array([[0, 0], [side_m, 0], [side_m, side_m], [0, side_m]][k], float)
        for i in range(n_side):
            p = start + (side_m * i / n_side) * np.array([np.cos(yaw), np.sin(yaw)])
            poses.append([p[0], p[1], yaw if i else yaw - np.pi / 4 * (k > 0)])
    return np.array(poses)


def _drifted_graph(loop: bool, bad_loop: bool = False) -> tuple[PoseGraph, np.ndarray]:
    truth = _square()
    odo = relative_pose(truth[:-1], truth[1:])
    odo[:, 2] += 0.01  # injected yaw drift [rad/step]
    odo[:, 0] *= 1.02  # and 2 % scale error
    g = PoseGraph(loss="soft_l1", f_scale=3.0)
    pose = truth[0].copy()
    g.add_node(pose)
    for k, z in enumerate(odo):
        pose = compose(pose, z)
        g.add_node(pose)
        g.add_edge(k, k + 1, z, sigma=(0.05, 0.05, 0.01))
    if loop:
        n = len(truth) - 1
        for i, j in ((0, n), (1, n), (0, n - 1)):
            g.add_edge(i, j, relative_pose(truth[i], truth[j]), sigma=(0.02, 0.02, 0.005))
    if bad_loop:
        g.add_edge(5, 25, np.array([3.0, -2.0, 1.0]), sigma=(0.02, 0.02, 0.005))
    return g, truth


def _numeric_jacobian(fun, v: np.ndarray, eps: float = 1e-6) -> np.ndarray:  # noqa: ANN001
    """Central differences of ``fun`` at (n,) ``v``: (m, n)."""
    step = eps * np.eye(v.size)
    return np.column_stack([(fun(v + step[k]) - fun(v - step[k])) / (2 * eps)
                            for k in range(v.size)])  # fmt: skip


def test_loop_closure_removes_injected_drift() -> None:
    g, truth = _drifted_graph(loop=False)
    before = np.linalg.norm(np.array(g.poses)[:, :2] - truth[:, :2], axis=1)
    assert before.max() > 1.0  # the drift is real
    g, truth = _drifted_graph(loop=True)
    x = g.optimize()
    after = np.linalg.norm(x[:, :2] - truth[:, :2], axis=1)
    assert after.max() < 0.35 * before.max()
    assert np.linalg.norm(x[-1, :2] - truth[-1, :2]) < 0.1  # the loop is closed


def test_robust_loss_resists_a_wrong_loop_closure() -> None:
    g, truth = _drifted_graph(loop=True, bad_loop=True)
    x = g.optimize()
    assert np.linalg.norm(x[-1, :2] - truth[-1, :2]) < 0.3


def test_analytic_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    g = PoseGraph(loss="linear")
    for p in rng.normal(0, 2, (5, 3)):
        g.add_node(p)
    for i, j in ((0, 1), (1, 2), (2, 3), (3, 4), (0, 4), (1, 3)):
        g.add_edge(i, j, rng.normal(0, 1, 3), information=np.diag(rng.uniform(1, 9, 3)))
    fun, jac = g.problem()
    v = np.array(g.poses)[1:].ravel()
    assert np.allclose(jac(v).toarray(), _numeric_jacobian(fun, v), atol=1e-6)
    assert jac(v).shape == (18, 12)  # node 0 is the fixed anchor


def test_heading_priors_take_out_a_heading_drift() -> None:
    # one free node after the fixed one: the odometry says +0.1 rad (sigma 0.01), a heading
    # prior says 0 (sigma 0.02): the weighted mean, 0.1 * 0.02^2 / (0.01^2 + 0.02^2) = 0.08
    g = PoseGraph(loss="linear")
    g.add_node(np.zeros(3))
    g.add_node(np.array([1.0, 0.0, 0.1]))
    g.add_edge(0, 1, np.array([1.0, 0.0, 0.1]), sigma=(0.01, 0.01, 0.01))
    g.add_heading(1, 0.0, 0.02)
    x = g.optimize()
    assert x[1, 2] == pytest.approx(0.08, abs=1e-6)
    # a chain whose odometry turns 0.01 rad a step too much, with a true heading prior on
    # every node: the heading error stays bounded instead of growing to 0.39 rad
    g, truth = _drifted_graph(loop=False)
    for k, p in enumerate(truth[1:], start=1):
        g.add_heading(k, p[2], 0.02)
    x = g.optimize()
    err = np.abs((x[:, 2] - truth[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    assert err.max() < 0.05
    fun, jac = g.problem()  # the heading rows' Jacobian, against finite differences
    v = np.array(g.poses)[1:].ravel()
    assert np.allclose(jac(v).toarray(), _numeric_jacobian(fun, v), atol=1e-5)


def test_loop_closures_are_applied_in_batches_while_mapping() -> None:
    """Three laps of an ellipse in the synthetic room, with exact odometry: the revisits close
    loops, and the graph is optimized after every ``optimize_every_loops`` of them (a search
    may add two at once), not only when mapping ends."""
    res = 0.05
    occ, org = synthetic_room(res)
    rng = np.random.default_rng(3)
    angles = CarmenLog.beam_angles(181)
    t = np.linspace(0.0, 6.0 * np.pi, 300)
    poses = np.stack([2.0 + np.cos(t), 4.0 + 2.5 * np.sin(t), np.zeros_like(t)], axis=1)
    poses[:, 2] = np.arctan2(np.gradient(poses[:, 1]), np.gradient(poses[:, 0]))
    cfg = SlamConfig(max_range_m=8.0, match_max_range_m=8.0, scans_per_submap=15)
    slam = SubmapSlam(cfg, poses[0])
    for k, p in enumerate(poses):
        r = raycast_occupied(occ, res, org, p, angles, 8.0)
        r = np.where(np.isfinite(r), r + rng.normal(0, 0.005, r.shape), np.nan)
        pts, kinds = scan_points(r, angles, cfg.min_range_m, cfg.max_range_m)
        odom = None if k == 0 else relative_pose(poses[k - 1], p)
        slam.add_scan(0.1 * k, pts, kinds, odom)
    every = cfg.optimize_every_loops
    assert slam.n_loops >= 4 * every
    assert slam.n_loops // (every + 1) <= slam.n_optimizations <= slam.n_loops // every


def _corridor_run(unseen_step_rel: float) -> tuple[np.ndarray, np.ndarray, SubmapSlam]:
    """A 24 m x 2.4 m corridor with boxes on its walls near both ends only, flown along its
    axis in 0.2 m steps with a 4 m, 360-beam laser and odometry 5 % long: the scans between
    the ends see nothing along the axis, so the front end drifts there with the odometry.
    Then a fix of the far end (the last node's true pose relative to the first, as a loop
    closure would give) and the final optimization. Returns the true poses (S, 3), the x
    errors (S,) [m] after it, and the SLAM."""
    res = 0.05
    occ = np.zeros((int(2.4 / res) + 2, int(24.0 / res) + 2), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    for x0 in (1.5, 3.0, 21.0, 22.5):
        c = int(x0 / res)
        occ[1:6, c : c + 4] = occ[-6:-1, c + 10 : c + 14] = True
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    xs = np.arange(1.0, 23.01, 0.2)
    truth = np.column_stack([xs, np.full_like(xs, 1.2), np.zeros_like(xs)])
    rng = np.random.default_rng(0)
    cfg = SlamConfig(max_range_m=4.0, match_max_range_m=4.0, unseen_step_rel=unseen_step_rel)
    slam = SubmapSlam(cfg, truth[0])
    for k, p in enumerate(truth):
        r = raycast_occupied(occ, res, (-res, -res), p, angles, 4.0)
        r = np.where(np.isfinite(r), r + rng.normal(0, 0.005, r.shape), np.nan)
        pts, kinds = scan_points(r, angles, cfg.min_range_m, cfg.max_range_m)
        odom = None if k == 0 else relative_pose(truth[k - 1], p) * np.array([1.05, 1.0, 1.0])
        slam.add_scan(0.1 * k, pts, kinds, odom)
    first, last = slam.node_ids[0], slam.node_ids[-1]
    fix = relative_pose(truth[slam.node_scan[0]], truth[slam.node_scan[-1]])
    slam.graph.add_edge(first, last, fix, sigma=cfg.loop_sigma)
    slam.loosen_unseen()
    slam.optimize(max_nfev=100)
    return truth, np.abs(slam.poses()[:, 0] - truth[:, 0]), slam


def test_the_final_optimization_moves_the_drift_where_the_scans_saw_nothing() -> None:
    """Loosened along the corridor where the matches followed the odometry, the front-end
    edges let the far end's fix take out the 0.6 m drift and put the correction in the
    corridor's blind middle; stiff (off), the robust loss outvotes the fix."""
    truth, err, slam = _corridor_run(1.0)
    unseen = np.diff(np.array(slam.unseen_sum), axis=0)  # (S - 1, 2, 2) per step
    blind = np.flatnonzero(unseen[:, 0, 0] > 0) + 1  # scans whose match left x alone
    assert 40 <= len(blind) <= 80
    assert unseen[:, 1, 1].max() < 1e-3 * unseen[:, 0, 0].max()  # across it: seen
    assert np.all((truth[blind, 0] > 3.5) & (truth[blind, 0] < 20.5))  # between the boxes
    ends = np.r_[0:15, len(truth) - 15 : len(truth)]
    assert err[ends].max() < 0.05
    _, stiff, _ = _corridor_run(0.0)
    assert stiff[ends].max() > 0.4  # the drift (5 % of ~12 m) stays


def test_a_loop_match_far_from_the_graph_must_score_high() -> None:
    from nav.slam.matcher import ScanMatch
    from nav.slam.offline import SlamConfig, loop_verdict

    def match(score: float, converged: bool = True, degenerate: int = 0) -> ScanMatch:
        return ScanMatch(np.zeros(3), np.eye(3), 0.9, 0.01, 5, converged, 0.9, score, degenerate)

    flight = SlamConfig(loop_far_m=0.1)
    near, far = np.array([0.05, 0.0, 0.0]), np.array([0.0, 0.28, 0.0])
    # 20 m flown since the submap: the drift gate allows 0.05 + 0.2 m and 0.02 + 0.01 rad
    assert loop_verdict(flight, match(0.75), near, 20.0) == "accepted"
    assert loop_verdict(flight, match(0.75), far, 20.0) == "gated"  # 0.28 m > 0.25 m
    assert loop_verdict(flight, match(0.75), far, 30.0) == "weak"  # 0.28 m < 0.35 m
    assert loop_verdict(flight, match(0.95), far, 30.0) == "accepted"
    assert loop_verdict(flight, match(0.5), near, 30.0) == "poor"  # below loop_min_score
    assert loop_verdict(flight, match(0.95, degenerate=1), near, 30.0) == "poor"
    assert loop_verdict(flight, match(0.95), np.array([0.0, 0.0, 0.04]), 30.0) == "gated"
    # off by default (logs without odometry drift far between loops)
    assert loop_verdict(SlamConfig(), match(0.75), far, 30.0) == "accepted"


def test_relative_pose_errors_known_answers() -> None:
    from nav.slam.offline import relative_pose_errors

    ref = np.column_stack([np.arange(6.0), np.zeros(6), np.zeros(6)])  # 1 m steps along x
    # a rigid motion of the whole trajectory costs nothing (no alignment needed)
    c, s = np.cos(0.5), np.sin(0.5)
    moved = np.column_stack([3 + c * ref[:, 0], -2 + s * ref[:, 0], np.full(6, 0.5)])
    trans, rot = relative_pose_errors(moved, ref)
    assert np.allclose(trans, 0.0) and np.allclose(rot, 0.0)
    # steps 10 % long: 0.1 m at every pair
    trans, rot = relative_pose_errors(ref * [1.1, 1, 1], ref)
    assert np.allclose(trans, 0.1) and np.allclose(rot, 0.0)
    # one wrong step (0.3 m sideways and 0.2 rad at pair 2), the rest carried along with it:
    # that pair only, and a step of 2 sees it once from each pair that spans it
    wrong = np.vstack(
        [ref[:3], compose(compose(ref[2], [1.0, 0.3, 0.2]), relative_pose(ref[3], ref[3:]))]
    )
    trans, rot = relative_pose_errors(wrong, ref)
    assert np.allclose(trans, [0, 0, 0.3, 0, 0]) and np.allclose(rot, [0, 0, 0.2, 0, 0])
    trans, rot = relative_pose_errors(wrong, ref, step=2)
    assert (
        trans[0] == pytest.approx(0.0)
        and np.all(trans[1:3] > 0.25)
        and np.allclose(rot, [0, 0.2, 0.2, 0])
    )


def test_whitened_residual_of_a_full_information_matrix_is_its_mahalanobis_norm() -> None:
    """An edge's whitened residual r = U e must satisfy r^T r = e^T Omega e for any symmetric
    positive definite Omega (U^T U = Omega). With a diagonal Omega the lower and the upper
    Cholesky factor give the same answer; with correlations only the upper one does."""
    omega = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]])
    g = PoseGraph(loss="linear")
    g.add_node(np.zeros(3))
    g.add_node(np.array([1.0, 0.0, 0.0]))
    z = np.array([0.9, 0.1, 0.05])
    g.add_edge(0, 1, z, information=omega)
    fun, _ = g.problem()
    r = fun(np.array([1.0, 0.0, 0.0]))
    e = np.array([1.0, 0.0, 0.0]) - z  # node 1 in node 0's frame (identity) minus z
    assert float(r @ r) == pytest.approx(float(e @ omega @ e), rel=1e-9)
