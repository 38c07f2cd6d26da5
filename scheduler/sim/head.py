"""The physical model of a simulated pan/tilt head and lens: limits, speeds, motions.

Pure: no clock, no I/O. A :class:`Motion` says where the head is ``elapsed`` seconds
after it started from an origin :class:`Pose`, so a receiver's position is a function
of its last command and the time asked about, and works on any clock.

The spec gives speed bytes but no degrees; the simulator's choices, plausible for a
PTZ head, are:

============  ==========================================================
pan           continuous, 0-360 degrees (right = increasing angle), wraps
tilt          end stops at -90 (straight down) and +30 degrees; 0 = horizon
zoom          0.0 (wide) to 1.0 (tele), end stops
focus         0.0 (near) to 1.0 (far), end stops
iris          0.0 (closed) to 1.0 (open), end stops
pan speed     byte 0x00-0x40: 0.5 to 100 deg/s, geometric (0x20 ~ 7.1 deg/s)
tilt speed    byte 0x00-0x3F: 0.5 to 60 deg/s, geometric (0x20 ~ 5.7 deg/s)
zoom          full travel in 10, 6, 4 or 2.5 s for zoom lens speed 0-3
focus, iris   full travel in 5 s and 3 s
go to preset  every axis moves together, arriving at once; the transit time is
              set by the slowest axis at top speed (pan 100, tilt 60 deg/s, zoom
              at the lens speed, focus full speed); pan takes the shorter way
autopan       continuous pan right at 10 deg/s
============  ==========================================================

Geometric speed curves match how joysticks are felt (fine control at the slow end);
the end points are those of a typical dome or mid-range head.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar

PAN_FULL_TURN = 360.0
TILT_MIN, TILT_MAX = -90.0, 30.0
PAN_SLOWEST, PAN_FASTEST = 0.5, 100.0
TILT_SLOWEST, TILT_FASTEST = 0.5, 60.0
PAN_SPEED_TOP, TILT_SPEED_TOP = 0x40, 0x3F
ZOOM_FULL_TRAVEL_S = (10.0, 6.0, 4.0, 2.5)
FOCUS_FULL_TRAVEL_S = 5.0
IRIS_FULL_TRAVEL_S = 3.0
AUTOPAN_DEG_S = 10.0
REPORT_MAX = 1023


@dataclass(frozen=True, slots=True)
class Pose:
    """Where the head and lens are: degrees for pan/tilt, 0-1 for the lens axes."""

    pan: float = 0.0
    tilt: float = 0.0
    zoom: float = 0.0
    focus: float = 0.5
    iris: float = 0.5


HOME = Pose()


def pan_speed_deg_s(byte: int) -> float:
    """Degrees per second for a pan speed byte 0x00-0x40."""
    return _geometric(byte, PAN_SPEED_TOP, PAN_SLOWEST, PAN_FASTEST)


def tilt_speed_deg_s(byte: int) -> float:
    """Degrees per second for a tilt speed byte 0x00-0x3F."""
    return _geometric(byte, TILT_SPEED_TOP, TILT_SLOWEST, TILT_FASTEST)


def zoom_rate(lens_speed: int) -> float:
    """Zoom travel per second (full range = 1.0) at zoom lens speed 0-3."""
    return 1.0 / ZOOM_FULL_TRAVEL_S[lens_speed]


FOCUS_RATE = 1.0 / FOCUS_FULL_TRAVEL_S
IRIS_RATE = 1.0 / IRIS_FULL_TRAVEL_S


def _geometric(byte: int, top: int, slowest: float, fastest: float) -> float:
    if not 0 <= byte <= top:
        raise ValueError(f"speed byte 0x{byte:02X} is outside 0x00-0x{top:02X}")
    return slowest * math.pow(fastest / slowest, byte / top)


def wrap_pan(degrees: float) -> float:
    wrapped = degrees % PAN_FULL_TURN
    # -1e-17 % 360 is 360.0 in floating point; keep the range half-open.
    return 0.0 if wrapped >= PAN_FULL_TURN else wrapped


def pan_delta(start: float, end: float) -> float:
    """The shorter signed way from ``start`` to ``end`` (-180 < delta <= 180)."""
    delta = (end - start) % PAN_FULL_TURN
    return delta - PAN_FULL_TURN if delta > PAN_FULL_TURN / 2 else delta


def _clamp(value: float, lo: float, hi: float) -> float:
    return min(hi, max(lo, value))


def to_count(value: float, lo: float, hi: float) -> int:
    """A position between two limit stops as a REPORT POSITION value 0-1023."""
    return round(_clamp((value - lo) / (hi - lo), 0.0, 1.0) * REPORT_MAX)


@dataclass(frozen=True, slots=True)
class Progress:
    """Where a motion has got to: the pose, whether it still changes, and the preset
    it is heading for or resting at (go-to and patrol), if any."""

    pose: Pose
    moving: bool
    preset: int | None = None


class Motion:
    """What the head is doing since its last command; ``at(origin, elapsed)`` says
    where that has got it."""

    __slots__ = ()
    mode: ClassVar[str] = "still"

    def at(self, origin: Pose, elapsed: float) -> Progress:
        return Progress(origin, moving=False)


@dataclass(frozen=True, slots=True)
class Still(Motion):
    mode: ClassVar[str] = "still"


@dataclass(frozen=True, slots=True)
class Drive(Motion):
    """Constant rates until told otherwise (manual movement, autopan). Tilt and the
    lens axes stop at their end stops; pan never does."""

    pan_rate: float = 0.0
    tilt_rate: float = 0.0
    zoom_rate: float = 0.0
    focus_rate: float = 0.0
    iris_rate: float = 0.0
    mode: ClassVar[str] = "manual"

    def at(self, origin: Pose, elapsed: float) -> Progress:
        t = max(0.0, elapsed)
        pose = Pose(
            pan=wrap_pan(origin.pan + self.pan_rate * t),
            tilt=_clamp(origin.tilt + self.tilt_rate * t, TILT_MIN, TILT_MAX),
            zoom=_clamp(origin.zoom + self.zoom_rate * t, 0.0, 1.0),
            focus=_clamp(origin.focus + self.focus_rate * t, 0.0, 1.0),
            iris=_clamp(origin.iris + self.iris_rate * t, 0.0, 1.0),
        )
        moving = (
            self.pan_rate != 0.0
            or _heading_on(pose.tilt, self.tilt_rate, TILT_MIN, TILT_MAX)
            or _heading_on(pose.zoom, self.zoom_rate, 0.0, 1.0)
            or _heading_on(pose.focus, self.focus_rate, 0.0, 1.0)
            or _heading_on(pose.iris, self.iris_rate, 0.0, 1.0)
        )
        return Progress(pose, moving)


@dataclass(frozen=True, slots=True)
class Spin(Drive):
    """Autopan: a pan right at a constant rate that only another command ends."""

    mode: ClassVar[str] = "autopan"


def autopan_drive() -> Spin:
    return Spin(pan_rate=AUTOPAN_DEG_S)


def _heading_on(value: float, rate: float, lo: float, hi: float) -> bool:
    """True if an axis at ``value`` moving at ``rate`` has not yet reached its stop."""
    return (rate > 0 and value < hi) or (rate < 0 and value > lo)


def transit_time(start: Pose, end: Pose, lens_speed: int) -> float:
    """Seconds a go-to takes from ``start`` to ``end``: the slowest axis at top speed."""
    return max(
        abs(pan_delta(start.pan, end.pan)) / PAN_FASTEST,
        abs(end.tilt - start.tilt) / TILT_FASTEST,
        abs(end.zoom - start.zoom) / zoom_rate(lens_speed),
        abs(end.focus - start.focus) / FOCUS_RATE,
    )


def interpolate(start: Pose, end: Pose, fraction: float) -> Pose:
    """The pose ``fraction`` (0-1) of the way from ``start`` to ``end``; iris stays."""
    f = _clamp(fraction, 0.0, 1.0)
    return Pose(
        pan=wrap_pan(start.pan + pan_delta(start.pan, end.pan) * f),
        tilt=start.tilt + (end.tilt - start.tilt) * f,
        zoom=start.zoom + (end.zoom - start.zoom) * f,
        focus=start.focus + (end.focus - start.focus) * f,
        iris=start.iris,
    )


@dataclass(frozen=True, slots=True)
class Transit(Motion):
    """A go-to: every axis moves together and arrives after ``duration`` seconds."""

    preset: int
    target: Pose
    duration: float
    mode: ClassVar[str] = "goto"

    def at(self, origin: Pose, elapsed: float) -> Progress:
        if elapsed >= self.duration:
            return Progress(replace(self.target, iris=origin.iris), False, self.preset)
        return Progress(
            interpolate(origin, self.target, elapsed / self.duration), True, self.preset
        )


@dataclass(frozen=True, slots=True)
class Tour(Motion):
    """A patrol: go to each stop in turn, rest ``dwell`` seconds, and start over.

    ``stops`` are (preset, pose) pairs fixed when the patrol starts. The first leg runs
    from wherever the head was; after that the cycle is stop 1, leg, stop 2, leg, ...,
    last stop, leg back to stop 1.
    """

    patrol: int
    stops: tuple[tuple[int, Pose], ...]
    dwell: float
    lens_speed: int
    mode: ClassVar[str] = "patrol"

    def at(self, origin: Pose, elapsed: float) -> Progress:
        poses = [replace(pose, iris=origin.iris) for _, pose in self.stops]
        numbers = [number for number, _ in self.stops]
        t = max(0.0, elapsed)
        first = transit_time(origin, poses[0], self.lens_speed)
        if t < first:
            return Progress(interpolate(origin, poses[0], t / first), True, numbers[0])
        t -= first
        count = len(poses)
        legs = [
            transit_time(poses[i], poses[(i + 1) % count], self.lens_speed) for i in range(count)
        ]
        period = count * self.dwell + math.fsum(legs)
        if period > 0:
            t %= period
        for i in range(count):
            if t < self.dwell:
                return Progress(poses[i], False, numbers[i])
            t -= self.dwell
            if t < legs[i]:
                after = (i + 1) % count
                pose = interpolate(poses[i], poses[after], t / legs[i])
                return Progress(pose, True, numbers[after])
            t -= legs[i]
        return Progress(poses[0], False, numbers[0])
