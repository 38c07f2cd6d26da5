"""A virtual RX457/RX557 telemetry receiver at one address.

:meth:`Receiver.handle` takes a typed command with the monotonic time it arrived;
:meth:`Receiver.state_at` says where the head is at any later time. Position is
never stepped: it is worked out from the last motion command and the time asked
about (see :mod:`scheduler.sim.head` for the speed model), so the receiver runs on
a fake clock as well as a real one.

Behaviour, where the spec is silent, follows Pelco-P / BBV practice (NOTES.md):

- Movement is latched. A manual frame is the whole joystick state: it replaces the
  previous movement (axes it does not name stop) and lasts until the next one, a
  stop, a go-to, autopan or a patrol. Stop halts everything where it is, a go-to in
  transit included.
- Save stores pan, tilt, zoom and focus where the head is now, even mid-move; the
  iris is left alone on recall (auto-iris lenses). Go to preset moves every axis
  together and arrives after a transit time set by the slowest axis. A go-to or
  erase of a preset never saved is ignored, as a real unit does, and recorded in
  ``ignored``.
- Autopan pans right continuously until another motion command or a stop.
- Patrol 1 visits the saved presets among 1-16, patrol 2 those among 17-32, in
  ascending order, resting ``patrol_dwell`` seconds (default 5) at each, and starts
  over until another motion command or a stop. The stops are fixed when the patrol
  starts. A patrol with no saved preset in its range is ignored and recorded.
- Relays 1-8 remember since when they are on; ON of a relay already on keeps its
  first time. The menu, once shown, stays shown (navigating it is not modelled).
  TX1500 keys and REPORT POSITION are recorded / answered; lawful frames the spec
  does not name are ignored and recorded.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from scheduler.protocol import (
    Autopan,
    Aux,
    AuxOff,
    AuxOn,
    Command,
    DisplayMenu,
    ErasePreset,
    Focus,
    GotoPreset,
    Iris,
    Move,
    Pan,
    PositionReport,
    ReportPosition,
    RunPatrol,
    SavePreset,
    Stop,
    Tilt,
    Tx1500Key,
    UnknownAdditional,
    Zoom,
    ZoomLensSpeed,
    describe,
)
from scheduler.protocol.frame import check_address
from scheduler.sim.head import (
    FOCUS_RATE,
    HOME,
    IRIS_RATE,
    PAN_FULL_TURN,
    TILT_MAX,
    TILT_MIN,
    Drive,
    Motion,
    Pose,
    Progress,
    Still,
    Tour,
    Transit,
    autopan_drive,
    pan_speed_deg_s,
    tilt_speed_deg_s,
    to_count,
    transit_time,
    zoom_rate,
)

PATROL_DWELL_S = 5.0
PATROL_PRESETS: dict[int, range] = {1: range(1, 17), 2: range(17, 33)}
DEFAULT_ZOOM_LENS_SPEED = 3
# Bounded so a receiver left running for days does not grow without end.
LOG_LIMIT = 1000


@dataclass(frozen=True, slots=True)
class Ignored:
    """A command the receiver received and did nothing with, and why."""

    at: float
    command: Command
    reason: str


@dataclass(frozen=True, slots=True)
class Effect:
    """What a command did: one line of text, and the answer if it asked for one."""

    text: str
    report: PositionReport | None = None
    ignored: bool = False


def _fmt(pose: Pose) -> str:
    return (
        f"pan {pose.pan:.1f}° tilt {pose.tilt:.1f}° zoom {pose.zoom:.2f} "
        f"focus {pose.focus:.2f} iris {pose.iris:.2f}"
    )


def _aux_name(aux: int) -> str:
    return f"aux {aux} ({Aux(aux).name.lower()})" if aux in set(Aux) else f"aux {aux}"


def report_of(address: int, pose: Pose) -> PositionReport:
    """The REPORT POSITION answer for ``pose``: each axis 0-1023 between its stops."""
    return PositionReport(
        address,
        pan=to_count(pose.pan, 0.0, PAN_FULL_TURN),
        tilt=to_count(pose.tilt, TILT_MIN, TILT_MAX),
        zoom=to_count(pose.zoom, 0.0, 1.0),
        focus=to_count(pose.focus, 0.0, 1.0),
    )


@dataclass(frozen=True, slots=True)
class ReceiverState:
    """A snapshot of one receiver at time ``at``.

    ``mode`` is still / manual / goto / autopan / patrol (the last motion command;
    a go-to that has arrived stays "goto" with ``moving`` False). ``preset`` is the
    preset a go-to or patrol is heading for or resting at.
    """

    address: int
    at: float
    pose: Pose
    mode: str
    moving: bool
    preset: int | None
    arrives_at: float | None
    patrol: int | None
    manual: Move | None
    presets: Mapping[int, Pose]
    relays_on: Mapping[int, float]
    zoom_lens_speed: int
    menu_shown: bool
    tx1500_keys: tuple[tuple[float, int], ...]
    ignored: tuple[Ignored, ...]

    @property
    def pan(self) -> float:
        return self.pose.pan

    @property
    def tilt(self) -> float:
        return self.pose.tilt

    @property
    def zoom(self) -> float:
        return self.pose.zoom

    @property
    def focus(self) -> float:
        return self.pose.focus

    @property
    def iris(self) -> float:
        return self.pose.iris

    def relay_on(self, aux: int) -> bool:
        return aux in self.relays_on

    def report(self) -> PositionReport:
        return report_of(self.address, self.pose)

    def summary(self) -> str:
        """One line for people: mode, position, relays."""
        mode = self.mode
        if mode != "still" and not self.moving:
            mode += " (still)"
        if self.preset is not None:
            mode += f" preset {self.preset}"
        relays = ",".join(str(a) for a in sorted(self.relays_on)) or "none"
        return f"#{self.address} {mode}: {_fmt(self.pose)}; relays on: {relays}"

    def to_json(self) -> dict[str, Any]:
        return {
            "address": self.address,
            "at": self.at,
            "mode": self.mode,
            "moving": self.moving,
            "pan": round(self.pan, 3),
            "tilt": round(self.tilt, 3),
            "zoom": round(self.zoom, 4),
            "focus": round(self.focus, 4),
            "iris": round(self.iris, 4),
            "preset": self.preset,
            "arrives_at": self.arrives_at,
            "patrol": self.patrol,
            "presets": sorted(self.presets),
            "relays_on": {str(a): t for a, t in sorted(self.relays_on.items())},
            "zoom_lens_speed": self.zoom_lens_speed,
            "menu_shown": self.menu_shown,
        }


class Receiver:
    """One simulated receiver. Not thread-safe on its own; :class:`SimLine` locks."""

    def __init__(
        self,
        address: int,
        *,
        home: Pose = HOME,
        zoom_lens_speed: int = DEFAULT_ZOOM_LENS_SPEED,
        patrol_dwell: float = PATROL_DWELL_S,
    ) -> None:
        self.address = check_address(address)
        self.patrol_dwell = patrol_dwell
        self._origin = home
        self._since = 0.0
        self._motion: Motion = Still()
        self._manual: Move | None = None
        # Still needs no time origin; the first command sets one on any clock.
        self._last_at = float("-inf")
        self._presets: dict[int, Pose] = {}
        self._relays: dict[int, float] = {}
        self._lens_speed = zoom_lens_speed
        self._menu = False
        self._keys: deque[tuple[float, int]] = deque(maxlen=LOG_LIMIT)
        self._ignored: deque[Ignored] = deque(maxlen=LOG_LIMIT)

    # -- time ------------------------------------------------------------------

    def _progress(self, at: float) -> Progress:
        return self._motion.at(self._origin, at - self._since)

    def _start(self, motion: Motion, at: float, manual: Move | None = None) -> None:
        self._origin = self._progress(at).pose
        self._since = at
        self._motion = motion
        self._manual = manual

    def pose_at(self, at: float) -> Pose:
        return self._progress(at).pose

    def report_at(self, at: float) -> PositionReport:
        return report_of(self.address, self.pose_at(at))

    @property
    def ignored(self) -> tuple[Ignored, ...]:
        return tuple(self._ignored)

    def state_at(self, at: float) -> ReceiverState:
        """A snapshot at ``at`` (not before the last command)."""
        progress = self._progress(at)
        motion = self._motion
        arrives = self._since + motion.duration if isinstance(motion, Transit) else None
        return ReceiverState(
            address=self.address,
            at=at,
            pose=progress.pose,
            mode=motion.mode,
            moving=progress.moving,
            preset=progress.preset,
            arrives_at=arrives,
            patrol=motion.patrol if isinstance(motion, Tour) else None,
            manual=self._manual,
            presets=MappingProxyType(dict(self._presets)),
            relays_on=MappingProxyType(dict(self._relays)),
            zoom_lens_speed=self._lens_speed,
            menu_shown=self._menu,
            tx1500_keys=tuple(self._keys),
            ignored=tuple(self._ignored),
        )

    # -- commands --------------------------------------------------------------

    def handle(self, command: Command, at: float) -> Effect:
        """Act on ``command`` received at monotonic time ``at``."""
        if at < self._last_at:
            raise ValueError(f"receiver {self.address}: time went back to {at} ({self._last_at})")
        self._last_at = at
        match command:
            case Move():
                return self._move(command, at)
            case Stop():
                return self._stop(at)
            case SavePreset():
                pose = self.pose_at(at)
                self._presets[command.preset] = pose
                return Effect(f"saved preset {command.preset} at {_fmt(pose)}")
            case ErasePreset():
                if self._presets.pop(command.preset, None) is None:
                    return self._ignore(command, at, f"preset {command.preset} was never saved")
                return Effect(f"erased preset {command.preset}")
            case GotoPreset():
                return self._goto(command, at)
            case AuxOn():
                since = self._relays.setdefault(command.aux, at)
                extra = "" if since == at else f" (already on for {at - since:.1f} s)"
                return Effect(f"{_aux_name(command.aux)} on{extra}")
            case AuxOff():
                was = self._relays.pop(command.aux, None)
                extra = " (already off)" if was is None else f" after {at - was:.1f} s"
                return Effect(f"{_aux_name(command.aux)} off{extra}")
            case ZoomLensSpeed():
                return self._zoom_speed(command.speed, at)
            case Autopan():
                spin = autopan_drive()
                self._start(spin, at)
                return Effect(f"autopan: panning right {spin.pan_rate:.1f}°/s")
            case RunPatrol():
                return self._patrol(command, at)
            case DisplayMenu():
                self._menu = True
                return Effect("menu shown")
            case Tx1500Key():
                self._keys.append((at, command.key))
                return Effect(f"tx1500 {command.key}# pressed")
            case ReportPosition():
                report = self.report_at(at)
                return Effect(
                    f"answered pan {report.pan} tilt {report.tilt} "
                    f"zoom {report.zoom} focus {report.focus}",
                    report=report,
                )
            case UnknownAdditional():
                return self._ignore(command, at, "an additional command the spec does not name")
        return self._ignore(command, at, f"no behaviour for {command.kind}")

    def _ignore(self, command: Command, at: float, reason: str) -> Effect:
        self._ignored.append(Ignored(at, command, reason))
        return Effect(f"ignored {describe(command)}: {reason}", ignored=True)

    def _drive_for(self, move: Move) -> Drive:
        pan = pan_speed_deg_s(move.pan_speed) if move.pan else 0.0
        tilt = tilt_speed_deg_s(move.tilt_speed) if move.tilt else 0.0
        zoom = zoom_rate(self._lens_speed) if move.zoom else 0.0
        focus = FOCUS_RATE if move.focus else 0.0
        iris = IRIS_RATE if move.iris else 0.0
        return Drive(
            pan_rate=-pan if move.pan is Pan.LEFT else pan,
            tilt_rate=-tilt if move.tilt is Tilt.DOWN else tilt,
            zoom_rate=-zoom if move.zoom is Zoom.OUT else zoom,
            focus_rate=-focus if move.focus is Focus.NEAR else focus,
            iris_rate=-iris if move.iris is Iris.CLOSE else iris,
        )

    def _move(self, move: Move, at: float) -> Effect:
        drive = self._drive_for(move)
        self._start(drive, at, manual=move)
        parts = []
        if move.pan:
            parts.append(f"pan {move.pan.name.lower()} {abs(drive.pan_rate):.1f}°/s")
        if move.tilt:
            parts.append(f"tilt {move.tilt.name.lower()} {abs(drive.tilt_rate):.1f}°/s")
        for axis, value in (("zoom", move.zoom), ("focus", move.focus), ("iris", move.iris)):
            if value:
                parts.append(f"{axis} {value.name.lower()}")
        return Effect("moving: " + ", ".join(parts))

    def _stop(self, at: float) -> Effect:
        was = self._progress(at)
        self._start(Still(), at)
        state = "stopped" if was.moving else "already still"
        return Effect(f"{state} at {_fmt(was.pose)}")

    def _goto(self, command: GotoPreset, at: float) -> Effect:
        target = self._presets.get(command.preset)
        if target is None:
            return self._ignore(command, at, f"preset {command.preset} was never saved")
        duration = transit_time(self.pose_at(at), target, self._lens_speed)
        self._start(Transit(command.preset, target, duration), at)
        return Effect(f"moving to {_fmt(target)}, arrives in {duration:.2f} s")

    def _patrol(self, command: RunPatrol, at: float) -> Effect:
        numbers = [n for n in PATROL_PRESETS[command.patrol] if n in self._presets]
        span = PATROL_PRESETS[command.patrol]
        if not numbers:
            reason = f"no preset among {span.start}-{span.stop - 1} is saved"
            return self._ignore(command, at, reason)
        stops = tuple((n, self._presets[n]) for n in numbers)
        self._start(Tour(command.patrol, stops, self.patrol_dwell, self._lens_speed), at)
        listed = ", ".join(str(n) for n in numbers)
        return Effect(f"patrol {command.patrol}: presets {listed}, {self.patrol_dwell:g} s at each")

    def _zoom_speed(self, speed: int, at: float) -> Effect:
        self._lens_speed = speed
        if isinstance(self._motion, Drive) and self._manual is not None and self._manual.zoom:
            # A zoom in progress carries on at the new speed from now.
            self._start(self._drive_for(self._manual), at, manual=self._manual)
        return Effect(f"zoom lens speed {speed}")
