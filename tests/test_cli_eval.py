"""``quadnav eval`` and :func:`sim.eval.evaluate` on a tiny room: rows, summary, failures,
resume, the default start and the fly tour."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from floorplan_helpers import write_walled_map

from maps.io import read_map
from nav.planning import ConfigurationSpace
from sim import eval as ev
from sim.cli import main


def _room(path, pillar: bool = True):  # noqa: ANN001, ANN202
    """A 6 x 4 m room at 5 cm/cell with 0.2 m walls (and a 0.5 x 1 m pillar)."""
    s = np.zeros((80, 120))
    if pillar:
        s[30:50, 70:80] = 100
    return write_walled_map(path, s)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return _room(tmp_path_factory.mktemp("maps") / "room.yaml")


@pytest.fixture(scope="module")
def batch(room, tmp_path_factory):
    """Seeds 0 and 1 with seed 1 made to crash inside its worker (fork inherits the patch)."""
    out = tmp_path_factory.mktemp("eval") / "batch"
    real = ev._build_task

    def crashing(spec, *a):  # noqa: ANN001, ANN202
        if spec.seed == 1:
            raise RuntimeError("injected crash")
        return real(spec, *a)

    mp = pytest.MonkeyPatch()
    mp.setattr(ev, "_build_task", crashing)
    try:
        results = ev.evaluate([room], [0, 1], tour_goals=1, workers=2, out=out)
    finally:
        mp.undo()
    return out, results


def test_a_batch_writes_rows_summary_figure_and_run_dirs(batch, room):
    out, results = batch
    ok, crashed = results
    assert (ok.seed, crashed.seed) == (0, 1)
    assert ok.completed and ok.safe and ok.collisions == 0 and ok.failure == ""
    assert ok.ate_rmse_m < 0.05 and ok.max_error_m < 0.1 and ok.yaw_rmse_deg < 1.0
    assert 1.0 < ok.nees_mean < 30.0
    assert math.isnan(ok.coverage) and math.isnan(ok.map_precision)  # no map was built
    assert crashed.crashed and "injected crash" in crashed.failure and not crashed.completed
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [r["seed"] for r in sorted(rows, key=lambda r: r["seed"])] == ["0", "1"]
    assert tuple(rows[0]) == ev.CSV_FIELDS
    by_seed = {r["seed"]: r for r in rows}
    assert by_seed["0"]["coverage"] == "" and float(by_seed["0"]["ate_rmse_m"]) == pytest.approx(
        ok.ate_rmse_m, rel=1e-5
    )
    summary = json.loads((out / "summary.json").read_text())
    o = summary["overall"]
    assert o["runs"] == 2 and o["failed_runs"] == 1 and o["completion_rate"] == 0.5
    assert o["ate_rmse_m_median"] == pytest.approx(ok.ate_rmse_m)
    assert summary["per_map"]["room"]["collisions"] == 0
    assert (out / "summary.png").stat().st_size > 10_000
    metrics = json.loads((out / "runs" / "room-seed0" / "metrics.json").read_text())
    assert metrics["ate_rmse_m"] == pytest.approx(ok.ate_rmse_m, abs=1e-4)
    assert metrics["start"] == pytest.approx(list(ev.default_start(read_map(room))))
    # the run directory replays in the viewer: frames over the whole flight
    from sim.telemetry import Replay

    replay = Replay(out / "runs" / "room-seed0" / "replay.npz")
    assert len(replay) > 100 and replay.stamps[-1] == pytest.approx(ok.sim_time_s, abs=0.1)
    assert not (out / "runs" / "room-seed1").exists()  # a crashed run leaves no directory


def test_the_same_command_resumes_and_runs_nothing_already_done(batch, room, capsys):
    out, results = batch
    before = (out / "results.csv").read_text()
    code = main(["eval", "--maps", str(room), "--seeds", "2", "--tour-goals", "1",
                 "--out", str(out)])  # fmt: skip
    assert code == 0
    assert (out / "results.csv").read_text() == before  # both pairs were there: no new rows
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["runs"] == 2 and line["failed_runs"] == 1


def test_resuming_with_other_settings_is_refused(batch, room, capsys):
    out, _ = batch
    code = main(["eval", "--maps", str(room), "--seeds", "2", "--tour-goals", "2",
                 "--out", str(out)])  # fmt: skip
    assert code == 2
    assert "other settings (tour_goals)" in capsys.readouterr().err


def test_a_run_over_its_time_limit_is_recorded_and_the_batch_goes_on(room, tmp_path):
    results = ev.evaluate([room], 2, tour_goals=1, workers=2, timeout_s=0.3, out=tmp_path / "t")
    assert [r.seed for r in results] == [0, 1]
    for r in results:
        assert r.failure == "timed out after 0.3 s wall time" and not r.completed
    assert json.loads((tmp_path / "t" / "summary.json").read_text())["overall"]["failed_runs"] == 2


def test_faults_run_each_pair_with_and_without(room):
    (clean, faulty) = ev.evaluate([room], [0], faults=["altimeter-spikes@5-9"], tour_goals=1)
    assert clean.faults == "" and faulty.faults == "altimeter-spikes@5-9"
    assert clean.safe and faulty.safe and clean.collisions == faulty.collisions == 0
    assert math.isnan(clean.fault_ate_rmse_m) and faulty.fault_ate_rmse_m < 0.05
    s = ev.summarize([clean, faulty])["overall"]
    assert s["clean"]["runs"] == s["faulted"]["runs"] == 1
    assert s["faulted"]["ate_rmse_m_median"] == pytest.approx(faulty.ate_rmse_m)


def test_default_start_is_the_centre_of_an_empty_room_and_clear_of_a_pillar(tmp_path):
    empty = read_map(_room(tmp_path / "empty.yaml", pillar=False))
    x, y, yaw = ev.default_start(empty)
    # 6 x 4 m room: the clearance peaks on the long axis y = 2 m; ties go to the centre x = 3
    assert (x, y, yaw) == pytest.approx((3.0, 2.0, 0.0), abs=0.051)
    pillar = read_map(_room(tmp_path / "pillar.yaml"))
    x, y, _ = ev.default_start(pillar)
    free = pillar.grid.states() == 0
    import cv2

    clear = cv2.distanceTransform(free.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    c = pillar.grid.world_to_cell(np.array([[x, y]]))[0]
    assert clear[c[1], c[0]] == pytest.approx(clear.max())
    assert x < 3.5  # the wider side of the pillar


def test_the_tour_stays_in_inflated_free_space_and_depends_on_the_seed(room):
    m = read_map(room)
    start = ev.default_start(m)
    cs = ConfigurationSpace(m.grid, ev.TOUR_RADIUS_M, ev.TOUR_MARGIN_M)
    tours = [ev.tour_waypoints(m, start[:2], seed, 3, 1.0) for seed in (0, 0, 1)]
    np.testing.assert_array_equal(tours[0], tours[1])
    assert tours[0].shape != tours[2].shape or not np.array_equal(tours[0], tours[2])
    for t in tours:
        assert np.all(t[:, 2] == 1.0)
        assert cs.path_is_free(np.vstack([start[:2], t[:, :2]]))
        legs = np.linalg.norm(np.diff(t[:, :2], axis=0), axis=1)
        assert legs.sum() > 2.0  # far-apart points, not a hop


def test_summary_statistics_of_known_runs() -> None:
    """Three runs with ATE 0.1, 0.2, 0.6 m and a crashed one (no ATE, no sim time): median
    0.2, mean 0.3, max 0.6 over the three; the crashed run counts as a run and a failure.
    (The batch tests summarize one run per block, where median, mean and max coincide.)"""
    runs = [
        ev.RunResult("room", 0, "", ate_rmse_m=0.1, slam_ate_rmse_m=0.5, completed=True,
                     safe=True, sim_time_s=10.0),
        ev.RunResult("room", 1, "", ate_rmse_m=0.6, slam_ate_rmse_m=0.1, completed=True,
                     safe=False, collisions=2, sim_time_s=10.0),
        ev.RunResult("office", 0, "", ate_rmse_m=0.2, slam_ate_rmse_m=0.3, completed=False,
                     safe=True, sim_time_s=10.0, failure="battery"),
        ev.RunResult("office", 1, "", failure="injected crash"),
    ]  # fmt: skip
    o = ev.summarize(runs)["overall"]
    assert o["runs"] == 4 and o["failed_runs"] == 1
    assert o["ate_rmse_m_median"] == pytest.approx(0.2)
    assert o["ate_rmse_m_mean"] == pytest.approx(0.3)
    assert o["ate_rmse_m_max"] == pytest.approx(0.6)
    assert o["slam_ate_rmse_m_median"] == pytest.approx(0.3)
    assert o["completion_rate"] == 0.5 and o["safe_rate"] == 0.5
    assert o["collisions"] == 2 and o["runs_with_collisions"] == 1
    room = ev.summarize(runs)["per_map"]["room"]
    assert room["ate_rmse_m_median"] == pytest.approx(0.35)  # mean of the middle two of 2
    assert math.isnan(ev.summarize(runs[3:])["overall"]["ate_rmse_m_median"])


def test_the_cruise_is_the_configs_when_it_gives_one_else_a_metre_over_the_floor(room, tmp_path):
    from maps.errors import BadInputError
    from sim.scenario import load_config

    m = read_map(room)  # floor 0 m, ceiling 2.6 m
    assert ev.cruise_height(m, None, load_config(None, {})) == 1.0
    given = tmp_path / "c.yaml"
    given.write_text("mission: {cruise_z_m: 1.2}\n")
    assert ev.cruise_height(m, str(given), load_config(given, {})) == 1.2
    # 1.5 m is the IR altimeter's whole range: the height would not be measured up there
    given.write_text("mission: {cruise_z_m: 1.5}\n")
    with pytest.raises(BadInputError, match="c.yaml: mission.cruise_z_m: .* between 0.3 and 1.3"):
        ev.cruise_height(m, str(given), load_config(given, {}))
