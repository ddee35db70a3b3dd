"""The live viewer: a running mission in the browser, paced to a chosen speed, with pause/step.

The runner owns time. Once per telemetry tick it calls, in this order::

    viewer.publish(frame)               # draw (throttled to the browser's frame rate)
    viewer.publish_map(snapshot)        # only when the map changed (throttled)
    for cmd in viewer.poll_commands():  # ground-station commands, oldest first
        ...
    viewer.pace(frame.stamp)            # sleep to `speed` x real time; blocks while paused

:class:`NullViewer` has the same interface and does nothing (headless runs), so the runner
needs no ``if viewer:`` branches.
"""

from __future__ import annotations

import contextlib
import errno
import io
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from maps.environment import Environment
from maps.errors import BadInputError
from maps.grid import OccupancyGrid
from sim.telemetry import Frame, MapSnapshot
from sim.viewer.station import GroundCommand, GroundStation

if TYPE_CHECKING:  # viser loads only with a LiveViewer: headless runs do not pay for it
    import viser

SPEED_CHOICES = ("0.5x", "1x", "2x", "5x", "10x", "max")  # GUI speed menu


def check_speed(speed: float) -> float:
    """``speed`` (simulated s per wall s; inf: as fast as it runs), BadInputError unless > 0."""
    if not speed > 0:
        raise BadInputError("--speed", f"must be > 0, got {speed}")
    return float(speed)


def speed_from_label(label: str) -> float:
    """'2x' -> 2.0, 'max' -> inf (as fast as the simulation runs)."""
    return math.inf if label == "max" else float(label.rstrip("x"))


def label_from_speed(speed: float) -> str:
    """The menu label of a speed factor (inf -> 'max', 2.0 -> '2x', 0.5 -> '0.5x')."""
    return "max" if math.isinf(speed) else f"{speed:g}x"


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence viser's banner (quadnav prints its own one-line URL)."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        yield


def _free_port(host: str, port: int) -> int:
    """The first TCP port from ``port`` to 65535 that ``host`` can listen on; BadInputError
    when the host cannot be bound at all or every such port is busy. viser itself catches a
    failed bind and tries the next port, forever when the address is the problem, and past
    65535 (measured: ``--host 999.1.1.1`` hung with no output, and so did ``--port 65535``
    with 65535 busy)."""
    try:
        family, kind, proto, _, addr = socket.getaddrinfo(
            host, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
        )[0]
    except OSError as exc:  # socket.gaierror (no such host)
        raise BadInputError("--host", f"cannot listen on {host} ({exc.strerror or exc})") from None
    reason = ""
    for candidate in range(port, 65536):
        with socket.socket(family, kind, proto) as sock:
            try:
                sock.bind((addr[0], candidate, *addr[2:]))
                return candidate
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE:  # the address, not the port
                    raise BadInputError(
                        "--host", f"cannot listen on {host} ({exc.strerror or exc})"
                    ) from None
                reason = exc.strerror or str(exc)
    raise BadInputError("--port", f"no free port from {port} to 65535 on {host} ({reason})")


def start_server(host: str = "127.0.0.1", port: int = 8080) -> viser.ViserServer:
    """A viser server bound to ``host`` (127.0.0.1 by default, never 0.0.0.0 unless asked).

    viser moves to the next free port when ``port`` is busy: read the real one with
    ``server.get_port()`` (see :func:`server_url`).

    Raises
    ------
    BadInputError
        When the port is outside 1..65535 or the host cannot be bound.
    """
    if not 0 < int(port) < 65536:
        raise BadInputError("--port", f"{port} is not a TCP port (1..65535)")
    port = _free_port(host, int(port))
    import viser

    try:
        with _quiet():
            return viser.ViserServer(host=host, port=int(port), verbose=False)
    except OSError as exc:
        raise BadInputError("--host", f"cannot listen on {host}:{port} ({exc})") from None


def server_url(server: viser.ViserServer) -> str:
    """The URL a browser on this machine opens for ``server`` (real port after any bump)."""
    host = server.get_host()
    if host in ("0.0.0.0", "::", ""):
        host = "127.0.0.1"
    if ":" in host:
        host = f"[{host}]"
    return f"http://{host}:{server.get_port()}"


def stop_server(server: viser.ViserServer) -> None:
    """Stop a server without viser's console message."""
    with _quiet():
        server.stop()


class Pacer:
    """Holds a simulation to ``speed`` x real time, with pause and single-step.

    ``pace(t)`` returns when the wall clock has caught up with sim time ``t``: the wall time
    since the anchor equals ``(t - t_anchor) / speed``. The anchor resets on the first call,
    on every speed change, on resume, and when the simulation lags more than ``max_lag_s``
    behind (no catching up in a burst). While paused, each ``pace`` call waits for one
    :meth:`step` (exactly one tick per step) or for :meth:`resume`.

    Parameters
    ----------
    speed
        Simulated seconds per wall second [-]; ``math.inf`` runs unpaced.
    clock, sleep
        Wall clock [s] and sleep [s] (injectable for tests).
    max_lag_s
        Largest lag [s] (wall) that is caught up rather than forgiven.
    """

    _SLICE_S = 0.05  # [s] longest single sleep, so pause and speed changes act quickly

    def __init__(
        self,
        speed: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        max_lag_s: float = 0.25,
    ) -> None:
        self._speed = check_speed(speed)
        self._clock = clock
        self._sleep = sleep
        self._max_lag_s = max_lag_s
        self._cond = threading.Condition()
        self._paused = False
        self._steps = 0
        self._closed = False
        self._anchor: tuple[float, float] | None = None  # (wall [s], sim [s])
        self.ticks = 0  # [-] pace calls that returned

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second [-] (inf: unpaced)."""
        return self._speed

    @speed.setter
    def speed(self, value: float) -> None:
        if not value > 0:
            raise ValueError(f"speed must be > 0, got {value}")
        with self._cond:
            self._speed = float(value)
            self._anchor = None
            self._cond.notify_all()

    @property
    def paused(self) -> bool:
        """True while the simulation is held."""
        return self._paused

    def pause(self) -> None:
        """Hold the simulation at its next ``pace`` call."""
        with self._cond:
            self._paused = True
            self._steps = 0
            self._cond.notify_all()

    def resume(self) -> None:
        """Run again (the pacing anchor restarts)."""
        with self._cond:
            self._paused = False
            self._steps = 0
            self._anchor = None
            self._cond.notify_all()

    def step(self) -> None:
        """While paused, let exactly one more ``pace`` call through."""
        with self._cond:
            if self._paused:
                self._steps += 1
                self._cond.notify_all()

    def close(self) -> None:
        """Release any waiting ``pace`` call for good (pacing stops)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def pace(self, sim_time_s: float) -> None:
        """Wait until the wall clock matches ``sim_time_s`` [s] at the current speed."""
        with self._cond:
            if self._paused and not self._closed:
                while self._paused and self._steps == 0 and not self._closed:
                    self._cond.wait(0.1)
                self._anchor = None
                if self._paused and self._steps > 0:
                    self._steps -= 1
                    self.ticks += 1
                    return
        while not self._closed:
            with self._cond:
                if self._paused or math.isinf(self._speed):
                    self._anchor = None
                    break
                now = self._clock()
                if self._anchor is None:
                    self._anchor = (now, sim_time_s)
                    break
                wall0, sim0 = self._anchor
                delay = wall0 + (sim_time_s - sim0) / self._speed - now
                if delay <= 0:
                    if delay < -self._max_lag_s:
                        self._anchor = (now, sim_time_s)
                    break
            self._sleep(min(delay, self._SLICE_S))
        self.ticks += 1


class Viewer(Protocol):
    """What the runner calls on a viewer (live or null)."""

    url: str

    def set_floorplan(self, grid: OccupancyGrid, environment: Environment) -> None: ...
    def publish(self, frame: Frame) -> None: ...
    def publish_map(self, snapshot: MapSnapshot) -> None: ...
    def pace(self, sim_time_s: float) -> None: ...
    def poll_commands(self) -> list[GroundCommand]: ...
    def show_refusal(self, reason: str) -> None: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class LiveConfig:
    """Live viewer throttling."""

    max_draw_hz: float = 30.0  # [Hz] wall-clock rate limit of scene redraws
    map_period_s: float = 1.0  # [s] wall-clock time between floor-texture uploads


class LiveViewer:
    """The browser viewer of a running mission, with the ground station.

    Parameters
    ----------
    host
        Interface to bind; 127.0.0.1 (this machine only) unless the user asks otherwise.
    port
        TCP port; the next free one is used if busy (see :attr:`url`).
    speed
        Initial simulated seconds per wall second [-] (inf: as fast as possible).
    config
        Throttling options.
    clock
        Wall clock [s] (throttling, stick timeout, pacing).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        speed: float = 1.0,
        config: LiveConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        from sim.viewer.scene import SceneView

        self.config = config or LiveConfig()
        self._clock = clock
        self.pacer = Pacer(speed, clock=clock)
        self.server = start_server(host, port)
        self.url = server_url(self.server)
        self.scene = SceneView(self.server)
        self.station = GroundStation(self.server, on_goal=self.scene.show_goal, clock=clock)
        self._lock = threading.RLock()  # guards the pending items and all drawing
        self._pending_frame: Frame | None = None
        self._pending_map: MapSnapshot | None = None
        self._last_draw = -math.inf
        self._last_map = -math.inf
        self._build_controls(speed)

    def _build_controls(self, speed: float) -> None:
        import viser

        gui = self.server.gui
        with gui.add_folder("Simulation", order=-1):
            choices = list(SPEED_CHOICES)
            label = label_from_speed(speed)
            if label not in choices:
                choices.append(label)
            self.speed_menu = gui.add_dropdown("Speed", choices, initial_value=label)
            self.speed_menu.on_update(
                lambda _e: setattr(self.pacer, "speed", speed_from_label(self.speed_menu.value))
            )
            self.pause_button = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.pause_button.on_click(lambda _e: self.toggle_pause())
            self.step_button = gui.add_button(
                "Step", icon=viser.Icon.PLAYER_TRACK_NEXT, disabled=True
            )
            self.step_button.on_click(lambda _e: self.pacer.step())
            self.walls_box = gui.add_checkbox("Show walls", True)
            self.walls_box.on_update(
                lambda _e: self.scene.set_walls_visible(bool(self.walls_box.value))
            )
            self.status = gui.add_markdown("t = 0.0 s")

    def toggle_pause(self) -> None:
        """Pause a running simulation or resume a paused one (the Pause/Run button)."""
        import viser

        if self.pacer.paused:
            self.pacer.resume()
            self.pause_button.label = "Pause"
            self.pause_button.icon = viser.Icon.PLAYER_PAUSE
            self.step_button.disabled = True
        else:
            self.pacer.pause()
            self.pause_button.label = "Run"
            self.pause_button.icon = viser.Icon.PLAYER_PLAY
            self.step_button.disabled = False
            self._flush(force=True)

    # ------------------------------------------------------------------ runner API
    def set_floorplan(self, grid: OccupancyGrid, environment: Environment) -> None:
        """Draw the true floorplan's walls (call once before the first frame)."""
        self.scene.set_floorplan(grid, environment)
        self.station.floor_z_m = environment.floor_z_m

    def publish(self, frame: Frame) -> None:
        """Hand over one telemetry frame (drawn now, or the next time a redraw is due)."""
        with self._lock:
            skipped = self._pending_frame
            if skipped is not None:  # a frame never drawn still extends the trail
                self.scene.add_trail_point(skipped.truth_position, draw=False)
            self._pending_frame = frame
            self._flush()

    def publish_map(self, snapshot: MapSnapshot) -> None:
        """Hand over the newest map (uploaded at most every ``map_period_s``)."""
        with self._lock:
            self._pending_map = snapshot
            self._flush()

    def _flush(self, force: bool = False) -> None:
        """Draw what is pending if its redraw is due (or ``force``)."""
        now = self._clock()
        with self._lock:
            snap = self._pending_map
            if snap is not None and (force or now - self._last_map >= self.config.map_period_s):
                self._pending_map = None
                self._last_map = now
                self.scene.set_map(snap)
            frame = self._pending_frame
            if frame is None:
                return
            if not force and now - self._last_draw < 1.0 / self.config.max_draw_hz:
                return
            self._pending_frame = None
            self._last_draw = now
            self.scene.update(frame)
            self.station.update(frame)
            self.status.content = (
                f"t = {frame.stamp:.1f} s · {label_from_speed(self.pacer.speed)}"
                + (" · **paused**" if self.pacer.paused else "")
            )

    def pace(self, sim_time_s: float) -> None:
        """Sleep so the run goes at the chosen speed; block while paused (one tick per Step)."""
        if self.pacer.paused:
            self._flush(force=True)
        self.pacer.pace(sim_time_s)

    def poll_commands(self) -> list[GroundCommand]:
        """Ground-station commands since the last call, oldest first."""
        return self.station.poll_commands()

    def show_refusal(self, reason: str) -> None:
        """Tell the operator why the vehicle refused the last command."""
        self.station.show_refusal(reason)

    def close(self) -> None:
        """Stop the server and release a paused runner."""
        self.pacer.close()
        stop_server(self.server)

    def __enter__(self) -> LiveViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class NullViewer:
    """A viewer that shows nothing and never blocks (headless runs)."""

    url = ""

    def __init__(self, *args: object, **kwargs: object) -> None:
        pass

    def set_floorplan(self, grid: OccupancyGrid, environment: Environment) -> None:
        """Do nothing."""

    def publish(self, frame: Frame) -> None:
        """Do nothing."""

    def publish_map(self, snapshot: MapSnapshot) -> None:
        """Do nothing."""

    def pace(self, sim_time_s: float) -> None:
        """Return at once."""

    def poll_commands(self) -> list[GroundCommand]:
        """No commands, ever."""
        return []

    def show_refusal(self, reason: str) -> None:
        """Do nothing."""

    def close(self) -> None:
        """Do nothing."""

    def __enter__(self) -> NullViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        pass
