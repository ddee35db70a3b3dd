"""Reference shaping: limits hold everywhere, endpoints exact, derivatives consistent."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nav.angles import wrap_angle
from nav.msgs import Setpoint
from nav.reference import PacedReference, Reference, Trapezoid

DT = 1e-3  # [s] sampling step of the checks
PATH = np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 4.0], [2.0, 6.0], [2.2, 6.1], [0.0, 0.5]])


def sampled(ref: Reference) -> dict[str, np.ndarray]:
    ts = np.arange(ref.start_time_s - 0.2, ref.end_time_s + 0.2, DT)
    out = ref.sample_many(ts)
    out["t"] = ts
    return out


def yaw_off_motion(s: dict[str, np.ndarray]) -> np.ndarray:
    """(k,) |yaw - direction of travel| [rad] of the samples moving faster than 1 mm/s."""
    v = s["velocity"]
    moving = np.linalg.norm(v[:, :2], axis=1) > 1e-3
    return np.abs(wrap_angle(np.arctan2(v[:, 1], v[:, 0]) - s["yaw"]))[moving]


def yaw_rate_integral_error(s: dict[str, np.ndarray]) -> float:
    """Largest gap [rad] between the yaw and the trapezoidal integral of the yaw rate."""
    rate = s["yaw_rate"]
    y_int = s["yaw"][0] + np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * DT)])
    return float(np.abs(y_int - np.unwrap(s["yaw"])).max())


@pytest.fixture(scope="module")
def ref() -> Reference:
    return Reference(PATH, altitude_m=1.2, start_time_s=3.0, start_yaw_rad=2.0)


@pytest.fixture(scope="module")
def samples(ref: Reference) -> dict[str, np.ndarray]:
    return sampled(ref)


def test_limits_hold_everywhere(samples: dict[str, np.ndarray]) -> None:
    p, v = samples["position"], samples["velocity"]
    assert np.linalg.norm(v, axis=1).max() <= 1.0 + 1e-9
    assert np.linalg.norm(samples["acceleration"], axis=1).max() <= 1.0 + 1e-9
    assert np.abs(samples["yaw_rate"]).max() <= 1.0 + 1e-9
    # finite differences (mean value theorem: bounded by the same limits)
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() / DT <= 1.0 + 1e-6
    assert np.linalg.norm(np.diff(v, axis=0), axis=1).max() / DT <= 1.0 + 1e-6
    assert np.abs(np.diff(np.unwrap(samples["yaw"]))).max() / DT <= 1.0 + 1e-6
    np.testing.assert_allclose(p[:, 2], 1.2)


def test_velocity_is_the_derivative_of_position(samples: dict[str, np.ndarray]) -> None:
    p, v, a = samples["position"], samples["velocity"], samples["acceleration"]
    # central differences: error O(dt^2 * jerk) on smooth parts, O(dt * a) at switches
    fd_v = (p[2:] - p[:-2]) / (2 * DT)
    assert np.abs(fd_v - v[1:-1]).max() < 2e-3
    # the integral of acceleration is the velocity (robust to acceleration steps)
    v_int = v[0] + np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (a[1:] + a[:-1]) * DT, 0)])
    assert np.abs(v_int - v).max() < 1e-2
    assert yaw_rate_integral_error(samples) < 1e-2  # yaw rate is the derivative of yaw


def test_endpoints_exact_and_at_rest(ref: Reference) -> None:
    s0 = ref.sample(ref.start_time_s)
    s1 = ref.sample(ref.end_time_s)
    assert isinstance(s0, Setpoint) and s1.stamp == ref.end_time_s
    np.testing.assert_array_equal(s0.position, [0.0, 0.0, 1.2])
    np.testing.assert_array_equal(s1.position, [0.0, 0.5, 1.2])
    for s in (s0, s1, ref.sample(ref.end_time_s + 10.0)):
        np.testing.assert_array_equal(s.velocity, 0.0)
        np.testing.assert_array_equal(s.acceleration, 0.0)
    assert s0.yaw == pytest.approx(2.0)
    assert s1.yaw == pytest.approx(math.atan2(0.5 - 6.1, 0.0 - 2.2))
    assert not ref.done(ref.end_time_s - 1e-6) and ref.done(ref.end_time_s)


def test_yaw_points_where_the_vehicle_goes(samples: dict[str, np.ndarray]) -> None:
    # the initial 2 rad turn is flown, not pivoted: the vehicle moves from t = 0 and yaw
    # reaches the heading after the yaw trapezoid, 2 rad / 1 rad/s + 1 rad/s / 2 rad/s^2
    v, t = samples["velocity"], samples["t"] - 3.0
    turn_end = 2.0 / 1.0 + 1.0 / 2.0  # [s]
    assert np.linalg.norm(v[(t > 0.05) & (t < turn_end)], axis=1).min() > 0.04
    moving = np.linalg.norm(v[:, :2], axis=1) > 1e-3
    heading = np.arctan2(v[:, 1], v[:, 0])
    err = (heading - samples["yaw"] + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(err[moving & (t >= turn_end)]).max() < 1e-9
    during = (t >= 0) & (t < turn_end)
    assert np.all(np.diff(samples["yaw"][during]) <= 1e-12)  # monotonic 2.0 -> 0.0
    assert samples["yaw"][during].min() >= -1e-9
    assert err[moving & (t > turn_end - 0.01) & (t < turn_end)] == pytest.approx(0.0, abs=1e-4)


def test_pivot_when_the_turn_is_large_or_disabled() -> None:
    line = np.array([[0.0, 0.0], [6.0, 0.0]])
    # 2.5 rad > 2 pi / 3: pivot by 2.5 - 2 pi / 3 first, fly the rest
    big = Reference(line, start_yaw_rad=2.5)
    s = sampled(big)
    pivot = big.sample(0.4)
    np.testing.assert_array_equal(pivot.velocity, 0.0)
    assert pivot.yaw < 2.5 and pivot.yaw_rate < 0.0
    still = np.linalg.norm(s["velocity"], axis=1) < 1e-12
    # pivot of 2.5 - 2.094 = 0.406 rad: triangle, 2 sqrt(0.406 / 2) s = 0.90 s
    moving_from = s["t"][(s["t"] > 0) & ~still].min()
    assert moving_from == pytest.approx(
        2.0 * math.sqrt((2.5 - 2.0 * math.pi / 3.0) / 2.0), abs=2e-3
    )
    assert np.abs(s["yaw_rate"]).max() <= 1.0 + 1e-9
    # disabled: the whole turn is a pivot, 2.5 / 1 + 1 / 2 = 3 s at rest
    old = Reference(line, start_yaw_rad=2.5, max_flying_turn_rad=0.0)
    assert old.sample(2.9).velocity == pytest.approx(np.zeros(3))
    assert old.duration == pytest.approx(3.0 + 7.0)


def test_start_velocity_is_continued() -> None:
    line = np.array([[0.0, 0.0], [3.0, 4.0], [8.0, 4.0]])
    d = np.array([0.6, 0.8, 0.0])
    # moving at 0.9 m/s at 30 degrees to the first segment, heading along the motion
    v0 = 0.9 * np.array(
        [math.cos(math.atan2(0.8, 0.6) - 0.5), math.sin(math.atan2(0.8, 0.6) - 0.5), 0]
    )
    yaw0 = math.atan2(0.8, 0.6) - 0.5
    ref = Reference(line, start_yaw_rad=yaw0, start_velocity=v0)
    s0 = ref.sample(0.0)
    np.testing.assert_allclose(s0.velocity, (v0 @ d) * d, atol=1e-12)
    assert s0.yaw == pytest.approx(yaw0)
    s = sampled(ref)
    assert np.linalg.norm(s["velocity"], axis=1).max() <= 1.0 + 1e-9
    assert np.linalg.norm(s["acceleration"], axis=1).max() <= 1.0 + 1e-9
    assert np.abs(s["yaw_rate"]).max() <= 1.0 + 1e-9
    assert np.abs(np.diff(np.unwrap(s["yaw"]))).max() / DT <= 1.0 + 1e-6
    # faster than from rest: the line starts at 0.9 cos(0.5) m/s instead of 0
    rest = Reference(line, start_yaw_rad=yaw0)
    assert ref.duration < rest.duration - 0.3
    # going backwards (projection < 0) starts from rest; too short to brake: lowered
    back = Reference(line, start_yaw_rad=yaw0, start_velocity=-v0)
    np.testing.assert_array_equal(back.sample(0.0).velocity, 0.0)
    short = Reference(np.array([[0.0, 0.0], [0.1, 0.0]]), start_velocity=np.array([1.0, 0, 0]))
    assert np.linalg.norm(short.sample(0.0).velocity) == pytest.approx(math.sqrt(0.2))
    # a turn too large to fly during the (short) first line: stop and pivot first
    hook = Reference(np.array([[0.0, 0.0], [0.3, 0.0]]), start_yaw_rad=1.5,
                     start_velocity=np.array([0.5, 0.0, 0.0]))  # fmt: skip
    np.testing.assert_array_equal(hook.sample(0.0).velocity, 0.0)
    with pytest.raises(ValueError, match="start_velocity"):
        Reference(line, start_velocity=np.array([1.0, 0.0]))


def test_a_held_first_line_keeps_the_yaw_and_ends_at_rest() -> None:
    # moving east at 1 m/s facing 60 deg off: brake 0.5 m east at that yaw, then go north
    path = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 3.0]])
    yaw0 = math.radians(60.0)
    v0 = np.array([1.0, 0.0, 0.0])
    ref = Reference(path, start_yaw_rad=yaw0, start_velocity=v0, hold_first_yaw=True)
    s = sampled(ref)
    np.testing.assert_allclose(ref.sample(0.0).velocity, v0, atol=1e-12)  # no step
    on_line = (s["t"] >= 0.0) & (s["position"][:, 1] < 1e-9)
    np.testing.assert_allclose(s["yaw"][on_line], yaw0)  # held while braking
    np.testing.assert_allclose(s["yaw_rate"][on_line], 0.0, atol=1e-9)
    assert s["position"][:, 0].max() == pytest.approx(0.5)  # no overshoot of the corner
    t_stop = 0.5 * 2.0 / 1.0  # [s] 1 m/s at 1 m/s^2 over 0.5 m: v^2 / (2 a) exactly
    np.testing.assert_allclose(ref.sample(t_stop).velocity, 0.0, atol=1e-9)
    assert s["yaw"][-1] == pytest.approx(math.pi / 2)  # then faces north
    assert np.linalg.norm(s["acceleration"], axis=1).max() <= 1.0 + 1e-9
    assert np.abs(s["yaw_rate"]).max() <= 1.0 + 1e-9
    # without the hold the yaw turns along the short line and the 60 deg it cannot fly
    # there is a pivot from rest: the speed steps from 1 m/s to 0
    free = Reference(path, start_yaw_rad=yaw0, start_velocity=v0)
    np.testing.assert_array_equal(free.sample(0.0).velocity, 0.0)
    with pytest.raises(ValueError, match="hold_first_yaw"):
        Reference(path, start_velocity=v0, hold_first_yaw=True)


def test_corners_stay_within_the_allowed_deviation(ref: Reference, samples) -> None:
    # distance of every sample to the polyline <= corner_deviation_m
    p = samples["position"][:, :2]
    a, b = PATH[:-1], PATH[1:]
    ab = b - a
    t = np.clip(np.einsum("kij,ij->ki", p[:, None, :] - a, ab) / (ab * ab).sum(1), 0, 1)
    d = np.linalg.norm(p[:, None, :] - (a + t[..., None] * ab), axis=2).min(axis=1)
    assert d.max() <= ref.corner_deviation_m + 1e-9


def test_straight_line_duration_matches_trapezoid() -> None:
    # 10 m at 1 m/s and 1 m/s^2: 1 s up (0.5 m), 9 s cruise (9 m), 1 s down (0.5 m)
    ref = Reference(np.array([[0.0, 0.0], [10.0, 0.0]]))
    assert ref.duration == pytest.approx(11.0)
    np.testing.assert_allclose(ref.sample(1.0).position, [0.5, 0.0, 1.0])
    mid = ref.sample(5.5)
    np.testing.assert_allclose(mid.position, [5.0, 0.0, 1.0])
    np.testing.assert_allclose(mid.velocity, [1.0, 0.0, 0.0])
    # short: triangle, 1 m -> peak sqrt(a L) = 1 m/s, duration 2 s
    tri = Trapezoid.fit(1.0, 0.0, 0.0, 2.0, 1.0)
    assert tri.peak == pytest.approx(1.0) and tri.duration == pytest.approx(2.0)


def test_climbing_segments_and_u_turns() -> None:
    path3 = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 1.5], [2.0, 0.0, 1.5], [0.0, 0.0, 1.5]])
    ref = Reference(path3, start_yaw_rad=0.5)
    s = sampled(ref)
    assert np.linalg.norm(s["velocity"], axis=1).max() <= 1.0 + 1e-9
    assert np.linalg.norm(s["acceleration"], axis=1).max() <= 1.0 + 1e-9
    np.testing.assert_allclose(ref.sample(ref.end_time_s).position, [0.0, 0.0, 1.5])
    # the U-turn is a stop, a pivot of pi - 2 pi / 3 rad and the last 2 pi / 3 flown, at
    # <= 1 rad/s: at rest only for the pivot's trapezoid, (pi / 3) / 1 rad/s + 1 / 2 s
    moving = np.linalg.norm(s["velocity"], axis=1) > 1e-9
    at_far_end = np.linalg.norm(s["position"] - [2.0, 0.0, 1.5], axis=1) < 1e-9
    rest = np.count_nonzero(at_far_end & ~moving) * DT
    assert rest == pytest.approx(math.pi / 3.0 + 0.5, abs=3e-3)
    assert ref.sample(ref.end_time_s).yaw == pytest.approx(-math.pi)
    assert np.abs(s["yaw_rate"]).max() <= 1.0 + 1e-9


def test_bad_input_raises() -> None:
    with pytest.raises(ValueError, match="shape"):
        Reference(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="max_speed"):
        Reference(PATH, max_speed_mps=0.0)
    single = Reference(np.array([[1.0, 2.0]]), altitude_m=0.7)
    assert single.duration == 0.0
    np.testing.assert_array_equal(single.sample(1.0).position, [1.0, 2.0, 0.7])


def test_a_corner_flown_faster_than_the_tangent_yaw_turns() -> None:
    # a square's two 90 deg corners (R = 0.05 / (sqrt 2 - 1) = 0.121 m): with the yaw
    # following the tangent, each arc is flown at w R = 0.121 m/s; with the yaw's own turn,
    # at sqrt(a R) = 0.347 m/s, the yaw at most the turn's lead (29.4 deg) off the motion
    square = np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0], [0.0, 5.0]])
    lag = math.radians(60.0)
    tied, free = Reference(square), Reference(square, max_yaw_lag_rad=lag)
    radius = 0.05 / (math.sqrt(2.0) - 1.0)
    for ref, corner_speed in ((tied, radius), (free, math.sqrt(radius))):
        s = sampled(ref)
        speed = np.linalg.norm(s["velocity"], axis=1)
        mid = (s["t"] > 2.0) & (s["t"] < ref.end_time_s - 2.0)
        assert speed[mid].min() == pytest.approx(corner_speed, rel=1e-3)
        assert np.linalg.norm(s["acceleration"], axis=1).max() <= 1.0 + 1e-9
        assert np.abs(s["yaw_rate"]).max() <= 1.0 + 1e-9
        assert np.abs(np.diff(np.unwrap(s["yaw"]))).max() / DT <= 1.0 + 1e-6
        off = yaw_off_motion(s)
        # the yaw turn: 0.5 s up to 1 rad/s, then 1 rad/s, centred on the 0.55 s arc
        lead = 0.25 + ((math.pi / 2 + 0.5) - radius * math.pi / 2 / corner_speed) / 2 - 0.5
        assert off.max() == pytest.approx(0.0 if ref is tied else lead, abs=2e-3)
    # per corner, (v - c)^2 / (a v) of braking and the arc's length at c instead of 1 m/s
    per_corner = [
        (1 - c) ** 2 + radius * math.pi / 2 * (1 / c - 1) for c in (radius, math.sqrt(radius))
    ]
    assert tied.duration - free.duration == pytest.approx(
        2 * (per_corner[0] - per_corner[1]), abs=1e-6
    )
    # yaw rate is the derivative of yaw through the turns as well
    assert yaw_rate_integral_error(sampled(free)) < 1e-2
    # a turn moves into the lines either side as far as they have the time: after 0.3 m
    # from rest it begins with the line, and stays within the lag
    hook = np.array([[0.0, 0.0], [0.3, 0.0], [0.3, 5.0]])
    early = Reference(hook, max_yaw_lag_rad=lag)
    assert [q.start for q in early._turns] == [0.0]
    s = sampled(early)
    assert yaw_off_motion(s).max() <= lag + 1e-9
    assert np.abs(s["yaw_rate"]).max() <= 1.0 + 1e-9
    # after a line with a turn of its own (from a start facing north) it could begin only
    # at the arc and would lag 73 deg at its end: the tangent yaw, at w R; and a limit
    # below the square's 29.4 deg gives the tangent yaw there too
    assert Reference(hook, start_yaw_rad=math.pi / 2, max_yaw_lag_rad=lag)._turns == []
    assert Reference(square, max_yaw_lag_rad=math.radians(25.0)).duration == tied.duration


def test_corners_whose_turns_would_overlap_share_one() -> None:
    # two left corners 0.6 m apart (a U): their turns would overlap, so one turn of pi
    # spans both arcs, within the lag; an S of the same corners turns by nothing net, the
    # yaw could not follow its arcs: the tangent yaw, as before
    lag = math.radians(60.0)
    u_turn = np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 0.6], [0.0, 0.6]])
    s_bend = np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 0.6], [10.0, 0.6]])
    shared = Reference(u_turn, max_yaw_lag_rad=lag)
    assert len(shared._turns) == 1
    assert shared._turns[0].profile.length == pytest.approx(math.pi)
    assert shared.duration < Reference(u_turn).duration - 2.0
    s = sampled(shared)
    assert yaw_off_motion(s).max() <= lag + 1e-9
    assert np.abs(s["yaw_rate"]).max() <= 1.0 + 1e-9
    bend = Reference(s_bend, max_yaw_lag_rad=lag)
    assert bend._turns == [] and bend.duration == Reference(s_bend).duration


def _fly_paced(paced: PacedReference, held: tuple[float, float], dt: float = 0.01):  # noqa: ANN202
    """Step ``paced`` with a vehicle on its setpoints but for the (t0, t1) [s] ``held``, when
    it stays where it was; (t, setpoint, vehicle position, rate) at each step."""
    t, pos, out = paced.reference.start_time_s, paced.sample(0.0).position.copy(), []
    while not paced.done(t) and t < 60.0:
        paced.advance(t, pos)
        sp = paced.sample(t)
        out.append((t, sp, pos.copy(), paced.rate))
        if not held[0] <= t < held[1]:
            pos = sp.position.copy()
        t += dt
    return out


def test_a_paced_reference_is_the_reference_while_the_vehicle_keeps_up() -> None:
    ref = Reference(PATH, start_time_s=3.0)
    trace = _fly_paced(PacedReference(ref, 0.35, 0.6), (math.inf, math.inf))
    assert trace[-1][0] == pytest.approx(ref.end_time_s, abs=0.011)
    for t, sp, _, rate in trace:
        own = ref.sample(t)
        assert rate == 1.0 and sp.stamp == t
        for a, b in ((sp.position, own.position), (sp.velocity, own.velocity),
                     (sp.acceleration, own.acceleration)):  # fmt: skip
            assert np.array_equal(a, b)
        assert (sp.yaw, sp.yaw_rate) == (own.yaw, own.yaw_rate)


@pytest.mark.parametrize("offset", [(0.5, 0.0), (0.0, 0.5), (-0.3, 0.0)])
def test_a_paced_reference_waits_only_for_a_vehicle_behind_it_beyond_the_lead(offset) -> None:
    # a vehicle ahead of the reference, beside it, or behind within lead_m is not waited
    # for: the clock is mission time, the setpoints the reference's
    ref = Reference(np.array([[0.0, 0.0], [10.0, 0.0]]))
    paced = PacedReference(ref, 0.35, 0.6)
    for t in np.arange(0.0, ref.end_time_s, 0.01):
        own = ref.sample(t)
        paced.advance(t, own.position + [offset[0], offset[1], 0.0])
        assert paced.rate == 1.0 and np.array_equal(paced.sample(t).position, own.position)
    assert paced.delay_s == 0.0 and paced.done(ref.end_time_s)


def test_a_paced_reference_waits_for_a_vehicle_held_back() -> None:
    # 10 m east at 1 m/s; the vehicle is held where it is from 4 s to 9 s
    ref = Reference(np.array([[0.0, 0.0], [10.0, 0.0]]))
    paced = PacedReference(ref, 0.35, 0.6)
    trace = _fly_paced(paced, (4.0, 9.0))
    t = np.array([tr[0] for tr in trace])
    p = np.array([tr[1].position for tr in trace])
    v = np.array([tr[1].velocity for tr in trace])
    a = np.array([tr[1].acceleration for tr in trace])
    lead = np.array([tr[1].position[0] - tr[2][0] for tr in trace])
    rate = np.array([tr[3] for tr in trace])
    held = (t > 4.0) & (t < 9.0)
    # the clock stops with the reference between 0.6 m ahead and 0.6 m plus the distance
    # the falling rate lets it run on (at most 1 m/s * 1 / (2 * 2/s) = 0.25 m)
    assert rate[held].min() == 0.0 and 0.6 <= lead[held].max() <= 0.85
    rest = held & (rate == 0.0)
    assert np.ptp(p[rest, 0]) == 0.0 and np.all(v[rest] == 0.0) and np.abs(a[rest]).max() < 1e-9
    # stopped from when the lead passed 0.6 m to the release
    assert paced.stopped_s == 0.0 and rest.sum() * 0.01 > 4.0
    # the chain rule: velocity and acceleration are the derivatives of what is flown
    np.testing.assert_allclose(np.diff(p[:, 0]) / 0.01, 0.5 * (v[1:, 0] + v[:-1, 0]), atol=0.02)
    np.testing.assert_allclose(v[1:, 0] - v[0, 0], np.cumsum(a[:-1, 0]) * 0.01, atol=0.03)
    assert np.abs(np.diff(rate)).max() <= 2.0 * 0.01 + 1e-12  # the rate's slew limits
    assert np.diff(rate).max() <= 1.0 * 0.01 + 1e-12
    assert np.abs(a[:, 0]).max() <= 2.0 + 1e-9 and np.abs(v[:, 0]).max() <= 1.0 + 1e-9
    # released, the vehicle catches up and the reference ends late by the time it stood
    assert lead[t > 12.0].max() < 0.35 and paced.delay_s > 4.0
    assert t[-1] == pytest.approx(ref.end_time_s + paced.delay_s, abs=0.011)


def test_a_paced_reference_needs_a_stop_lead_beyond_its_lead() -> None:
    ref = Reference(np.array([[0.0, 0.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="lead_m"):
        PacedReference(ref, 0.6, 0.35)
    with pytest.raises(ValueError, match="positive"):
        PacedReference(ref, 0.35, 0.6, fall_per_s=0.0)


def test_a_paced_reference_leads_only_its_horizontal_acceleration() -> None:
    ref = Reference(PATH, altitude_m=1.2)
    paced = PacedReference(ref, 0.35, 0.6, accel_lead_s=0.25)
    for t in np.arange(0.0, ref.end_time_s, 0.01):
        own, ahead = ref.sample(t), ref.sample(t + 0.25)
        paced.advance(t, own.position)
        sp = paced.sample(t)
        assert np.array_equal(sp.position, own.position)
        assert np.array_equal(sp.velocity, own.velocity)
        assert np.array_equal(sp.acceleration[:2], ahead.acceleration[:2])
        assert sp.acceleration[2] == own.acceleration[2]
        assert (sp.yaw, sp.yaw_rate) == (own.yaw, own.yaw_rate)
    with pytest.raises(ValueError, match="accel_lead_s"):
        PacedReference(ref, accel_lead_s=-0.1)


def _tracking(accel_lead_s: float) -> tuple[float, float]:
    """(RMS velocity error [m/s], top speed [m/s]) of the default vehicle and flight
    controller, on its true state, flying an L (4 m east, 3 m north) at 1 m/s and 1 m/s^2."""
    from true_state_flight import TrueStateFlight

    flight = TrueStateFlight((0.0, 0.0, 1.0))
    ref = Reference(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]]), altitude_m=1.0)
    paced = PacedReference(ref, accel_lead_s=accel_lead_s)
    errors, speeds = [], []
    for k in range(int((ref.end_time_s + 2.0) * 100)):  # the position loop's 100 Hz
        t = k * 0.01
        v = flight.estimate(t).velocity
        errors.append(math.dist(v[:2], ref.sample(t).velocity[:2]))
        speeds.append(math.hypot(v[0], v[1]))
        flight.step(paced.sample(t))
    return float(np.sqrt(np.mean(np.square(errors)))), max(speeds)


def test_a_led_acceleration_feed_forward_follows_the_reference_closer() -> None:
    # given each acceleration only when the reference has it, the vehicle's tilt comes
    # ~0.2 s late: it falls behind at each change and overshoots the speed to catch up
    late_error, late_top = _tracking(0.0)
    error, top = _tracking(0.25)
    # (0.149 m/s RMS and 1.32 m/s at the top without the lead, 0.051 and 1.11 with it)
    assert error < 0.5 * late_error and top < late_top - 0.15


def test_each_point_is_reached_where_the_reference_comes_to_it(
    ref: Reference, samples: dict[str, np.ndarray]
) -> None:
    """``reached`` counts the points passed: it steps by one at a time, at each point (a
    stop or a pivot) or at the middle of its blended corner, corner_deviation_m from it."""
    counts = np.array([ref.reached(float(t)) for t in samples["t"]])
    assert counts[0] == 0 and counts[-1] == len(ref.points)
    assert set(np.diff(counts)) <= {0, 1}
    steps = np.flatnonzero(np.diff(counts)) + 1  # the samples where a point is reached
    assert list(counts[steps]) == list(range(1, len(ref.points) + 1))
    for k, i in enumerate(steps):
        gap = np.linalg.norm(samples["position"][i] - ref.points[k])
        assert gap < ref.corner_deviation_m + 1e-3, (k, gap)
        if k:  # a point is not counted before the reference is near it
            before = np.linalg.norm(samples["position"][i - 2] - ref.points[k])
            assert before > gap or gap < 1e-3
