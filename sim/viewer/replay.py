"""Replay a finished run in the browser: ``quadnav view RUNDIR``.

A run directory holds ``replay.npz`` (written by :class:`sim.telemetry.ReplayWriter`) and
``map.yaml`` (+ image), the map the flight software used or built. The replay shows the frame
at the time chosen on a slider, with play/pause and a speed menu; the floor texture is the map
snapshot recorded at or before that time.
"""

from __future__ import annotations

import threading
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from maps.environment import Environment
from maps.errors import BadInputError
from maps.grid import OccupancyGrid
from maps.io import read_map
from sim.telemetry import Replay
from sim.viewer.live import server_url, start_server, stop_server
from sim.viewer.scene import SceneView
from sim.viewer.station import GroundStation

REPLAY_SPEEDS = ("0.25x", "0.5x", "1x", "2x", "5x", "10x", "20x")  # GUI speed menu


def frame_index_at(stamps: np.ndarray, t: float) -> int:
    """Index of the frame shown at time ``t`` [s]: the last frame stamped at or before ``t``.

    Times before the first frame show the first one.

    Parameters
    ----------
    stamps
        (n,) non-decreasing frame stamps [s], n >= 1.
    """
    i = int(np.searchsorted(stamps, t, side="right")) - 1
    return min(max(i, 0), len(stamps) - 1)


@dataclass
class RunData:
    """What ``quadnav view`` shows: the replay, and the floorplan if the run has one."""

    replay: Replay
    floorplan: OccupancyGrid | None  # walls; None: from the last map snapshot, if any
    environment: Environment
    truth_positions: np.ndarray  # (n, 3) true positions of every frame in W [m]
    source: str  # where the walls came from: "map.yaml", "replay map", or "none"


def load_run(rundir: str | Path) -> RunData:
    """Read a run directory for replay.

    Raises
    ------
    BadInputError
        When ``rundir`` is missing or not a directory, has no ``replay.npz``, or the replay
        or map is unreadable or corrupt.
    """
    root = Path(rundir)
    if not root.is_dir():
        raise BadInputError(str(root), "no such run directory (pass the --out DIR of a run)")
    path = root / "replay.npz"
    if not path.is_file():
        raise BadInputError(str(path), "missing: this is not a quadnav run directory")
    try:
        replay = Replay(path)
        n = len(replay)
        if n == 0:
            raise BadInputError(str(path), "the replay holds no frames")
        positions = np.stack([replay.frame(i).truth_position for i in range(n)])
        last_map = replay.map_at(float(replay.stamps[-1]))
    except BadInputError:
        raise
    except (KeyError, IndexError, ValueError, TypeError, OSError, zipfile.BadZipFile) as exc:
        msg = f"corrupt quadnav replay ({type(exc).__name__}: {exc})"
        raise BadInputError(str(path), msg) from None
    yaml_path = root / "map.yaml"
    if yaml_path.is_file():
        map_file = read_map(yaml_path)  # BadInputError naming the file and field
        return RunData(replay, map_file.grid, map_file.environment, positions, "map.yaml")
    if last_map is not None:
        return RunData(replay, last_map.grid, Environment(), positions, "replay map")
    return RunData(replay, None, Environment(), positions, "none")


class ReplayViewer:
    """A finished run in the browser: time slider, play/pause, speed.

    Parameters
    ----------
    run
        The loaded run (:func:`load_run`).
    host, port
        Where to listen (127.0.0.1 by default; a busy port moves to the next free one).
    """

    def __init__(self, run: RunData, host: str = "127.0.0.1", port: int = 8080) -> None:
        self.run = run
        self.stamps = np.asarray(run.replay.stamps, dtype=float)
        self.server = start_server(host, port)
        self.url = server_url(self.server)
        self.scene = SceneView(self.server)
        if run.floorplan is not None:
            self.scene.set_floorplan(run.floorplan, run.environment)
        else:
            self.scene.environment = run.environment
        self.station = GroundStation(
            self.server, floor_z_m=run.environment.floor_z_m, commands=False
        )
        self._lock = threading.RLock()
        self.index: int | None = None  # frame on screen
        self._map_stamp: float | None = None
        self.playing = False
        self.speed = 1.0  # [-] simulated seconds per wall second while playing
        self._build_controls()
        self.show_index(0)

    def _build_controls(self) -> None:
        gui = self.server.gui
        t0, t1 = float(self.stamps[0]), float(self.stamps[-1])
        dt = float(np.median(np.diff(self.stamps))) if len(self.stamps) > 1 else 0.1
        with gui.add_folder("Replay", order=-1):
            self.slider = gui.add_slider("Time [s]", t0, max(t1, t0 + dt), max(dt, 1e-3), t0)
            self.slider.on_update(lambda _e: self.show_time(float(self.slider.value)))
            self.play_button = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.play_button.on_click(lambda _e: self.toggle_play())
            self.speed_menu = gui.add_dropdown("Speed", REPLAY_SPEEDS, initial_value="1x")
            self.speed_menu.on_update(
                lambda _e: setattr(self, "speed", float(self.speed_menu.value.rstrip("x")))
            )
            self.walls_box = gui.add_checkbox("Show walls", True)
            self.walls_box.on_update(
                lambda _e: self.scene.set_walls_visible(bool(self.walls_box.value))
            )
            self.status = gui.add_markdown("")

    @property
    def time(self) -> float:
        """The time on the slider [s]."""
        return float(self.slider.value)

    def toggle_play(self) -> None:
        """Start or stop playback (from the end, play restarts at the beginning)."""
        with self._lock:
            self.playing = not self.playing
            if self.playing and self.time >= self.stamps[-1]:
                self.slider.value = float(self.stamps[0])  # type: ignore[misc]
            self.play_button.label = "Pause" if self.playing else "Play"
            self.play_button.icon = (
                viser.Icon.PLAYER_PAUSE if self.playing else viser.Icon.PLAYER_PLAY
            )

    def advance(self, wall_dt_s: float) -> None:
        """Move the slider on by ``wall_dt_s`` x speed while playing; stop at the end."""
        with self._lock:
            if not self.playing:
                return
            t = min(self.time + wall_dt_s * self.speed, float(self.stamps[-1]))
            self.slider.value = t  # type: ignore[misc]
            if t >= self.stamps[-1]:
                self.toggle_play()

    def show_time(self, t: float) -> None:
        """Show the frame at time ``t`` [s] (see :func:`frame_index_at`)."""
        self.show_index(frame_index_at(self.stamps, t))

    def show_index(self, i: int) -> None:
        """Show frame ``i``: vehicle, estimate, scan, path, the trail up to it, its map."""
        with self._lock:
            if i == self.index:
                return
            frame = self.run.replay.frame(i)
            if self.index is None or i < self.index:
                self.scene.reset_trail(self.run.truth_positions[:i])
            else:  # playing forward: extend the trail by the frames passed over
                for p in self.run.truth_positions[self.index + 1 : i]:
                    self.scene.add_trail_point(p, draw=False)
            self.scene.update(frame)
            self.station.update(frame)
            snap = self.run.replay.map_at(float(self.stamps[i]))
            if snap is not None and snap.stamp != self._map_stamp:
                self.scene.set_map(snap)
                self._map_stamp = snap.stamp
            self.index = i
            self.status.content = f"frame {i + 1} / {len(self.stamps)} · t = {frame.stamp:.2f} s"

    def close(self) -> None:
        """Stop the server."""
        stop_server(self.server)


def serve_replay(
    rundir: str | Path,
    host: str = "127.0.0.1",
    port: int = 8080,
    stop_event: threading.Event | None = None,
    on_ready: Callable[[ReplayViewer], None] | None = None,
    period_s: float = 0.05,
) -> None:
    """Serve a run's replay until ``stop_event`` is set (or Ctrl-C), then stop the server.

    Parameters
    ----------
    rundir
        The run directory (``--out DIR`` of fly/goto/explore).
    host, port
        Where to listen.
    stop_event
        Set it to return; None serves until interrupted.
    on_ready
        Called once with the viewer when it is listening (prints the URL, or hands it to a
        test).
    period_s
        Playback update period [s] (wall).

    Raises
    ------
    BadInputError
        For a bad run directory (before anything listens).
    """
    run = load_run(rundir)
    viewer = ReplayViewer(run, host, port)
    stop = stop_event or threading.Event()
    try:
        if on_ready is not None:
            on_ready(viewer)
        last = time.monotonic()
        while not stop.wait(period_s):
            now = time.monotonic()
            viewer.advance(now - last)
            last = now
    finally:
        viewer.close()
