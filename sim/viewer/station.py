"""The ground station: telemetry, mission commands and manual sticks in the viewer's GUI panel.

The browser's controls run in viser's threads; what the user asks for is queued as
:class:`GroundCommand` values, and the runner drains them with
:meth:`GroundStation.poll_commands` once per telemetry tick (thread-safe).

Manual mode works like a remote control with self-centring sticks: four sliders (roll, pitch,
yaw rate, climb) in [-1, 1]. The sticks spring back to 0 (the runner holds a hover) when the
user presses "Release sticks", when manual control is switched off, or when no stick has moved
for ``StationConfig.stick_timeout_s`` (a dead man's switch: a browser tab left alone, or a lost
connection, never keeps the vehicle flying on an old stick deflection).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from nav.mission import COMMANDS
from sim.telemetry import Frame

if TYPE_CHECKING:  # viser is imported only when a station is built (headless runs skip it)
    import viser

COMMAND_KINDS = tuple(k for k in COMMANDS if k != "hover")  # the mission's, hover aside
STICK_LABELS = ("Roll (+ right)", "Pitch (+ forward)", "Yaw rate (+ left)", "Climb (+ up)")


@dataclass(frozen=True, slots=True)
class GroundCommand:
    """One request from the ground station to the vehicle.

    ``kind`` is one of :data:`COMMAND_KINDS`. ``target`` is the goal (x, y, z) in W [m] for
    "goto", else None. ``sticks`` is (roll, pitch, yaw_rate, climb), each in [-1, 1], for
    "manual", else None; the runner scales them to its own limits. Stick signs: roll +1 banks
    right (positive roll about body x, moves toward body -y), pitch +1 noses down (positive
    pitch about body y, moves forward), yaw rate +1 turns counter-clockwise seen from above
    (positive about z), climb +1 rises. All zeros means hover where you are.
    """

    kind: str
    target: tuple[float, float, float] | None = None  # (x, y, z) in W [m] for "goto"
    sticks: tuple[float, float, float, float] | None = None  # [-1, 1] each, for "manual"

    def __post_init__(self) -> None:
        if self.kind not in COMMAND_KINDS:
            raise ValueError(f"unknown ground command {self.kind!r}; one of {COMMAND_KINDS}")
        if (self.kind == "goto") != (self.target is not None):
            raise ValueError("a 'goto' command needs a target, other commands take none")
        if (self.kind == "manual") != (self.sticks is not None):
            raise ValueError("a 'manual' command needs sticks, other commands take none")
        if self.sticks is not None and (
            len(self.sticks) != 4 or not all(-1.0 <= s <= 1.0 for s in self.sticks)
        ):
            raise ValueError(f"sticks must be 4 values in [-1, 1], got {self.sticks}")
        if self.target is not None and (
            len(self.target) != 3 or not np.all(np.isfinite(np.asarray(self.target, dtype=float)))
        ):
            raise ValueError(f"a goto target must be 3 finite numbers (x, y, z), got {self.target}")


class CommandQueue:
    """A thread-safe FIFO of :class:`GroundCommand` (GUI threads put, the runner drains).

    Consecutive "manual" commands collapse into the newest when drained: only the latest
    stick position matters.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: list[GroundCommand] = []

    def put(self, command: GroundCommand) -> None:
        """Append one command."""
        with self._lock:
            self._items.append(command)

    def drain(self) -> list[GroundCommand]:
        """All queued commands in order (consecutive manual ones merged); empties the queue."""
        with self._lock:
            items, self._items = self._items, []
        out: list[GroundCommand] = []
        for c in items:
            if out and c.kind == "manual" and out[-1].kind == "manual":
                out[-1] = c
            else:
                out.append(c)
        return out

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)


def floor_point(
    ray_origin: tuple[float, float, float] | np.ndarray,
    ray_direction: tuple[float, float, float] | np.ndarray,
    floor_z_m: float,
) -> tuple[float, float] | None:
    """Where a click ray meets the floor plane, or None when it points up or along it.

    Solves ``o_z + t d_z = floor_z`` for ``t > 0``: ``t = (floor_z - o_z) / d_z``.

    Parameters
    ----------
    ray_origin, ray_direction
        (3,) ray in W [m] and its direction (any length).
    floor_z_m
        Floor height in W [m].

    Returns
    -------
    (x, y) in W [m], or None.
    """
    o = np.asarray(ray_origin, dtype=float)
    d = np.asarray(ray_direction, dtype=float)
    if abs(d[2]) < 1e-9:
        return None
    t = (floor_z_m - o[2]) / d[2]
    if t <= 0:
        return None
    p = o + t * d
    return float(p[0]), float(p[1])


def _fmt(v: float, spec: str, unit: str = "") -> str:
    return "n/a" if not np.isfinite(v) else f"{v:{spec}}{unit}"


def telemetry_markdown(frame: Frame, floor_z_m: float = 0.0) -> str:
    """The telemetry panel's text for one frame (a markdown table).

    Altitude is the estimated height above the floor (what the vehicle believes); speed is
    the frame's horizontal speed.
    """
    soc = _fmt(100 * frame.battery_remaining, ".0f")
    health = "healthy" if frame.ekf_healthy else "**UNHEALTHY**"
    gates = ", ".join(
        f"{name} {int(v[0])}/{int(v[1])}" for name, v in sorted(frame.gate_counts.items())
    )
    rows = [
        ("Time", _fmt(frame.stamp, ".1f", " s")),
        ("Mode", f"**{frame.mode}**"),
        ("Battery", f"{_fmt(frame.battery_v, '.2f', ' V')} ({soc} %)"),
        ("Altitude", _fmt(float(frame.est_position[2]) - floor_z_m, ".2f", " m")),
        ("Speed", _fmt(frame.speed_mps, ".2f", " m/s")),
        ("EKF", health),
        ("Gates (ok/rej)", gates or "n/a"),
        ("Coverage", _fmt(100 * frame.coverage, ".1f", " %")),
    ]
    return "| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)


@dataclass(frozen=True)
class StationConfig:
    """Ground-station behaviour."""

    stick_timeout_s: float = 2.0  # [s] sticks spring back to 0 after this long without input
    stick_step: float = 0.05  # [-] slider resolution
    goal_height_m: float = 1.0  # [m] default goal height above the floor for "goto"


class GroundStation:
    """Telemetry panel, mission command buttons and manual sticks on a viser GUI.

    Parameters
    ----------
    server
        The viser server whose GUI panel this station fills.
    floor_z_m
        Floor height in W [m] (click-on-floor goals and altitude above the floor).
    on_goal
        Called with the (x, y, z) goal [m] whenever a "goto" is queued (to mark it in the
        scene), or None.
    commands
        False for a read-only station (replay): telemetry only, no command controls.
    config
        Timeouts and defaults.
    clock
        Monotonic wall clock [s] for the stick timeout (injectable for tests).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        floor_z_m: float = 0.0,
        on_goal: Callable[[tuple[float, float, float]], None] | None = None,
        commands: bool = True,
        config: StationConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        import viser

        self.server = server
        self.floor_z_m = floor_z_m
        self.config = config or StationConfig()
        self._on_goal = on_goal
        self._clock = clock
        self._queue = CommandQueue()
        self._lock = threading.RLock()
        self._internal = False  # True while the station itself moves the GUI (no echo)
        self._last_stick_input = clock()
        self._armed_click: Callable | None = None
        gui = server.gui
        with gui.add_folder("Telemetry"):
            self._telemetry = gui.add_markdown("*waiting for the first frame*")
            self._battery = gui.add_progress_bar(0.0, color="green")
        self.commands_enabled = commands
        if not commands:
            return
        with gui.add_folder("Commands"):
            self.buttons = {
                "takeoff": gui.add_button("Take off", icon=viser.Icon.PLANE_DEPARTURE),
                "explore": gui.add_button("Explore", icon=viser.Icon.MAP_SEARCH),
                "return_home": gui.add_button("Return home", icon=viser.Icon.HOME),
                "land": gui.add_button("Land", icon=viser.Icon.PLANE_ARRIVAL, color="red"),
            }
            for kind, button in self.buttons.items():
                button.on_click(self._sender(kind))
            self.goal_xy = gui.add_vector2("Goal x, y [m]", (0.0, 0.0), step=0.1)
            self.goal_z = gui.add_number(
                "Goal height [m]", self.config.goal_height_m, min=0.1, max=10.0, step=0.1
            )
            self.goto_button = gui.add_button("Go to goal", icon=viser.Icon.FLAG)
            self.goto_button.on_click(lambda _e: self._send_goto())
            self.pick_button = gui.add_button(
                "Pick goal on floor", icon=viser.Icon.CLICK, hint="then click the floor"
            )
            self.pick_button.on_click(lambda _e: self.arm_floor_click())
            self._last_sent = gui.add_markdown("")
        with gui.add_folder("Manual (remote control)"):
            self.manual = gui.add_checkbox("Manual control", False)
            self.manual.on_update(lambda _e: self._manual_toggled())
            self.sticks = [
                gui.add_slider(
                    label, -1.0, 1.0, self.config.stick_step, 0.0, disabled=True,
                    marks=((-1.0, "-1"), (0.0, "0"), (1.0, "+1")),
                )
                for label in STICK_LABELS
            ]  # fmt: skip
            for s in self.sticks:
                s.on_update(lambda _e: self._sticks_moved())
            self.release_button = gui.add_button("Release sticks", icon=viser.Icon.HAND_STOP)
            self.release_button.on_click(lambda _e: self.release_sticks())

    # ------------------------------------------------------------------ queue
    def send(self, command: GroundCommand) -> None:
        """Queue a command for the runner (a mission command also ends manual control)."""
        if command.kind != "manual" and self.commands_enabled and self.manual.value:
            with self._internal_update():
                self._zero_sticks()
                self.manual.value = False  # type: ignore[misc]  # viser's props typing
                for s in self.sticks:
                    s.disabled = True
        self._queue.put(command)
        if self.commands_enabled:
            text = command.kind
            if command.target is not None:
                text += " ({:.2f}, {:.2f}, {:.2f}) m".format(*command.target)
            if command.sticks is not None:
                text += " [" + ", ".join(f"{s:+.2f}" for s in command.sticks) + "]"
            self._last_sent.content = f"sent: `{text}`"

    def show_refusal(self, reason: str) -> None:
        """Show under the buttons why the vehicle refused the last command."""
        if self.commands_enabled:
            self._last_sent.content = f"**refused**: {reason}"

    def _sender(self, kind: str) -> Callable[[object], None]:
        """A button callback that queues ``GroundCommand(kind)``."""
        return lambda _event: self.send(GroundCommand(kind))

    def poll_commands(self) -> list[GroundCommand]:
        """The commands queued since the last call, oldest first (called by the runner).

        Also applies the stick timeout, so a runner polling every tick gets the spring-back.
        """
        self.check_stick_timeout()
        return self._queue.drain()

    # ------------------------------------------------------------------ goto
    def _send_goto(self) -> None:
        x, y = (float(v) for v in self.goal_xy.value)
        target = (x, y, self.floor_z_m + float(self.goal_z.value))
        if self._on_goal is not None:  # mark the goal before the runner can see the command
            self._on_goal(target)
        self.send(GroundCommand("goto", target=target))

    def arm_floor_click(self) -> None:
        """Make the next click on the floor in the 3D view a "goto" goal."""
        with self._lock:
            if self._armed_click is not None:
                return

            def on_click(event: viser.SceneClickEvent) -> None:
                self.floor_clicked(event.ray_origin, event.ray_direction)

            self._armed_click = on_click
            self.server.scene.on_click()(on_click)
            self.pick_button.disabled = True

    def floor_clicked(
        self,
        ray_origin: tuple[float, float, float],
        ray_direction: tuple[float, float, float],
    ) -> None:
        """Handle a scene click ray in W: set the goal where it meets the floor and go there.

        Clicks that miss the floor (at the sky) keep the pick armed.
        """
        xy = floor_point(ray_origin, ray_direction, self.floor_z_m)
        if xy is None:
            return
        with self._lock:
            if self._armed_click is not None:
                self.server.scene.remove_click_callback(self._armed_click)
                self._armed_click = None
            self.pick_button.disabled = False
        with self._internal_update():
            self.goal_xy.value = xy  # type: ignore[misc]  # viser's props typing
        self._send_goto()

    # ------------------------------------------------------------------ manual
    class _Internal:
        def __init__(self, station: GroundStation) -> None:
            self.station = station

        def __enter__(self) -> None:
            self.station._lock.acquire()
            self.station._internal = True

        def __exit__(self, *exc: object) -> None:
            self.station._internal = False
            self.station._lock.release()

    def _internal_update(self) -> GroundStation._Internal:
        return GroundStation._Internal(self)

    def _zero_sticks(self) -> None:
        for s in self.sticks:
            s.value = 0.0  # type: ignore[misc]  # viser's props typing

    @property
    def stick_values(self) -> tuple[float, float, float, float]:
        """Current stick positions (roll, pitch, yaw rate, climb), each in [-1, 1]."""
        v = [float(np.clip(s.value, -1.0, 1.0)) for s in self.sticks]
        return (v[0], v[1], v[2], v[3])

    def _manual_toggled(self) -> None:
        if self._internal:
            return
        on = bool(self.manual.value)
        with self._internal_update():
            self._zero_sticks()
            for s in self.sticks:
                s.disabled = not on
        self._last_stick_input = self._clock()
        self.send(GroundCommand("manual", sticks=(0.0, 0.0, 0.0, 0.0)))

    def _sticks_moved(self) -> None:
        if self._internal:
            return
        if not self.manual.value:  # sticks are locked outside manual mode
            with self._internal_update():
                self._zero_sticks()
            return
        self._last_stick_input = self._clock()
        self.send(GroundCommand("manual", sticks=self.stick_values))

    def release_sticks(self) -> None:
        """Centre all sticks (hover) and tell the runner, if in manual mode."""
        with self._internal_update():
            self._zero_sticks()
        self._last_stick_input = self._clock()
        if self.manual.value:
            self.send(GroundCommand("manual", sticks=(0.0, 0.0, 0.0, 0.0)))

    def check_stick_timeout(self) -> bool:
        """Spring the sticks back if none moved for ``stick_timeout_s``; True if it did."""
        if not self.commands_enabled or not self.manual.value:
            return False
        if not any(s != 0.0 for s in self.stick_values):
            return False
        if self._clock() - self._last_stick_input < self.config.stick_timeout_s:
            return False
        self.release_sticks()
        return True

    # ------------------------------------------------------------------ telemetry
    def update(self, frame: Frame) -> None:
        """Show one frame's telemetry."""
        self._telemetry.content = telemetry_markdown(frame, self.floor_z_m)
        soc = float(np.clip(np.nan_to_num(frame.battery_remaining), 0.0, 1.0))
        self._battery.value = 100.0 * soc  # type: ignore[misc]  # viser's props typing
        self._battery.color = "green" if soc > 0.3 else ("yellow" if soc > 0.15 else "red")
        self.check_stick_timeout()
