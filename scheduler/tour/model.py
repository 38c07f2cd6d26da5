"""The site and tour schema: pydantic models with every range from the BBV spec.

What a file may hold, and what each value means::

    site:                                  # exactly one, in any file
      name: harbour
      timezone: Europe/London
      location: {latitude: 51.5, longitude: -0.12}
      defaults: {resume_after: 2m, transit: 3s, relay_limits: {wash: 10s}}
      buses:
        main: {port: sim://main, baud: 9600, format: 8N1, address_gap: 80ms}
      cameras:
        gate: {address: 1, home: 1, wash_preset: 9, aux: {lights: 1, wiper: 2, wash: 3}}
    tours:                                 # window schedules; repeat until the window ends
      night-perimeter:
        cameras: [gate, quay]
        schedule: {window: {from: dusk, to: dawn}}
        steps:
          - goto: 3
            dwell: 10s
          - patrol: 1
            for: 2m
          - move: left
            speed: 0x20
            for: 3s
          - wait: 5s
    jobs:                                  # maintenance: once per trigger, then back
      wash: {cameras: all, schedule: {cron: "0 3 * * *"}, stagger: 90s,
             steps: [{goto: wash}, {wash: 8s}, {wiper: 6s}]}
    relays:                                # an aux output held on through a window
      yard-lights: {cameras: [gate], aux: lights, schedule: {window: {from: dusk+10m, to: dawn}}}
    alarms:                                # presets on events (MQTT, POST /events/NAME)
      gate-pir:
        on: {mqtt: site/alarms/gate-pir, payload: "ON", off: "OFF"}   # or {event: gate-pir}
        cameras: [gate, car-park]
        goto: 4                            # or per camera: {gate: 4, car-park: wash}
        hold: 2m                           # or while: active (until OFF; hold caps it)
        retrigger: extend                  # extend | restart | ignore
        rank: above-manual                 # default below-manual

Steps are one-key mappings whose key says what they do: ``goto`` (preset 1-32, home or
wash; ``dwell``, ``transit``), ``patrol`` (1 or 2, ``for``), ``autopan`` (a duration),
``move`` (directions, ``speed`` or ``pan_speed``/``tilt_speed``, ``zoom_speed`` 0-3,
``for``), ``wash``/``wiper``/``lights`` (a duration), ``aux`` (1-8 or a name, ``for``)
and ``wait``. Tours and jobs share the routine options ``repeat`` (forever, N, or a
duration), ``direction`` (forward, backward, alternate), ``random``, ``jitter`` (dwell
+/-), ``stagger`` (between cameras), ``end`` (home, stay, return or a preset), ``seed``
and ``priority`` (0-99, higher wins among routines of the same class).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import timedelta
from functools import cached_property, lru_cache
from typing import Annotated, Any, ClassVar, Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError, available_timezones

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    TypeAdapter,
    ValidationInfo,
    field_validator,
    model_validator,
)

from scheduler.bus.pacing import BAUD_MAX, BAUD_MIN, LineFormat, slot_time
from scheduler.errors import LineFormatError
from scheduler.protocol import Aux
from scheduler.tour.fields import (
    AddressField,
    AuxNumber,
    AuxRef,
    CameraSet,
    Directions,
    Duration,
    EndPosition,
    Name,
    PanSpeed,
    PatrolNumber,
    PositiveDuration,
    Preset,
    PresetRef,
    Priority,
    RepeatField,
    Speed,
    TiltSpeed,
    ZoomSpeed,
    bbv_error,
    format_duration,
    shown,
    suggest,
)
from scheduler.tour.schedule import Place, Schedule

__all__ = [
    "DEFAULT_ALARM_HOLD_LIMIT",
    "DEFAULT_AUX",
    "DEFAULT_RELAY_LIMITS",
    "STEP_VERBS",
    "Alarm",
    "AlarmSource",
    "AutopanStep",
    "AuxStep",
    "Bundle",
    "Bus",
    "Camera",
    "Defaults",
    "Definition",
    "DefinitionKind",
    "GotoStep",
    "Job",
    "LightsStep",
    "Location",
    "MaintenanceJob",
    "Mark",
    "MoveStep",
    "Mqtt",
    "MqttTls",
    "Origin",
    "PatrolStep",
    "Payload",
    "RelayJob",
    "RelayStep",
    "Routine",
    "Site",
    "Step",
    "StepRoutine",
    "Topic",
    "Tour",
    "WaitStep",
    "WashStep",
    "WiperStep",
    "definition_kind",
    "section_of",
    "topic_problem",
]

_MODEL = ConfigDict(
    frozen=True,
    extra="forbid",
    validate_by_name=True,
    validate_by_alias=True,
    serialize_by_alias=True,
)

# The 24June04 revision of the spec: lights 1, wiper 2, wash 3. A site renames or adds
# outputs per camera where its wiring differs.
DEFAULT_AUX: dict[str, int] = {a.name.lower(): int(a) for a in Aux}
# Maximum time an output may be held on. Wash pumps run dry and wear fast, so wash gets
# a small limit; lights must last a winter night (about 16 h dusk to dawn in London).
DEFAULT_RELAY_LIMITS: dict[str, timedelta] = {
    "wash": timedelta(seconds=10),
    "wiper": timedelta(minutes=1),
    "lights": timedelta(hours=18),
    "default": timedelta(hours=1),
}


# An alarm holds its cameras for at most this long unless the site says otherwise: a
# lost OFF, or a hold written in hours by mistake, must not keep the tours off all night.
DEFAULT_ALARM_HOLD_LIMIT = timedelta(hours=1)


class _Model(BaseModel):
    model_config = _MODEL


# --- the site -----------------------------------------------------------------------


class Location(_Model):
    """Where the site is, for sun times (degrees; elevation in metres, optional)."""

    latitude: float = Field(ge=-90, le=90)
    longitude: float = Field(ge=-180, le=180)
    elevation: float | None = Field(default=None, ge=0, le=9000)


def _format_read_as_number(value: object) -> str | None:
    """The format an unquoted ``8E1`` or ``7E2`` spelled, which YAML read as a number
    (80.0, 700.0); None for any other value."""
    if isinstance(value, float):
        for data in range(5, 9):
            for stop in (1, 2):
                if value == data * 10.0**stop:
                    return f"{data}E{stop}"
    return None


class Bus(_Model):
    """One RS422 line: the port URL (any pyserial URL, or sim://) and its framing."""

    port: str = Field(min_length=1, examples=["/dev/ttyUSB0", "socket://10.0.0.5:4001"])
    baud: int = Field(default=9600, ge=BAUD_MIN, le=BAUD_MAX)
    format: str = Field(default="8N1", examples=["8N1", "8E1", "7E2"])
    gap: Duration = Field(default=timedelta(0), description="extra time after every frame")
    address_gap: Duration = Field(
        default=timedelta(0), description="least time between two frames to one address"
    )

    @field_validator("format", mode="before")
    @classmethod
    def _valid_format(cls, value: object) -> str:
        if not isinstance(value, str):
            spelled = _format_read_as_number(value)
            hint = f": YAML reads an unquoted {spelled} as a number, quote it" if spelled else ""
            raise bbv_error(f"format must look like 8N1, got {value!r}{hint}")
        try:
            return LineFormat.parse(value).label
        except LineFormatError as err:
            raise bbv_error(str(err)) from None

    @property
    def line_format(self) -> LineFormat:
        return _line_format(self.format, self.baud)

    @property
    def slot_s(self) -> float:
        """Seconds from one frame start to the next on a saturated line (frame + gap)."""
        return slot_time(self.line_format, self.gap.total_seconds())

    @property
    def capacity_fps(self) -> float:
        """Frames per second the line carries back to back: 120 at 9600 8N1."""
        return 1.0 / self.slot_s


@lru_cache(maxsize=64)
def _line_format(text: str, baud: int) -> LineFormat:
    # Parsed once per format and baud (a LineFormat is immutable): the calendar checks
    # of 5,000 tours parsed one bus's format ~75,000 times, 0.6 s of their 4.3 s under
    # cProfile. Not cached on the model: model_copy(update=...) would keep a stale one.
    return LineFormat.parse(text, baud=baud)


def _aux_map(value: object) -> object:
    """``[wiper, wash]`` -> the spec's numbers for those names; mappings pass through."""
    if isinstance(value, list | tuple):
        out: dict[str, int] = {}
        for item in value:
            if not isinstance(item, str) or item not in DEFAULT_AUX:
                raise bbv_error(
                    "aux list items are lights, wiper or wash (for other outputs write a "
                    f"mapping such as {{floodlight: 4}}), got {item!r}"
                    f"{suggest(str(item), list(DEFAULT_AUX))}"
                )
            if item in out:
                raise bbv_error(f"aux {item!r} is listed twice")
            out[item] = DEFAULT_AUX[item]
        return out
    return value


class Camera(_Model):
    """One receiver on a bus. ``aux`` names its outputs (default lights 1, wiper 2, wash 3)."""

    address: AddressField
    bus: Name | None = Field(default=None, description="the site's only bus if left out")
    home: Preset | None = None
    wash_preset: Preset | None = None
    transit: Duration | None = Field(default=None, description="time a preset move takes")
    aux: Annotated[dict[Name, AuxNumber], Field(validate_default=True)] = Field(
        default_factory=lambda: dict(DEFAULT_AUX)
    )
    description: str = ""

    @field_validator("aux", mode="before")
    @classmethod
    def _aux_list(cls, value: object) -> object:
        return _aux_map(value)

    @field_validator("aux")
    @classmethod
    def _aux_unique(cls, value: dict[str, int]) -> dict[str, int]:
        seen: dict[int, str] = {}
        for name, number in value.items():
            if number in seen:
                raise bbv_error(f"aux {number} is named both {seen[number]!r} and {name!r}")
            seen[number] = name
        return value

    def aux_number(self, ref: int | str) -> int | None:
        """The output number for a name or number, or None if the camera lacks it."""
        if isinstance(ref, int):
            return ref
        return self.aux.get(ref)

    def aux_name(self, number: int) -> str | None:
        for name, value in self.aux.items():
            if value == number:
                return name
        return None


def _limits(value: object) -> object:
    if isinstance(value, Mapping):
        return {**{k: format_duration(v) for k, v in DEFAULT_RELAY_LIMITS.items()}, **value}
    return value


class Defaults(_Model):
    """Site-wide defaults: how long manual control holds a camera, relay on-time limits,
    which outputs may switch on while the relay journal is unavailable."""

    resume_after: PositiveDuration = Field(
        default=timedelta(minutes=2), description="manual control lapses after this idle time"
    )
    transit: Duration = Field(
        default=timedelta(seconds=3), description="time a preset move takes, unless a camera says"
    )
    relay_limits: Annotated[dict[Name, PositiveDuration], Field(validate_default=True)] = Field(
        default_factory=lambda: dict(DEFAULT_RELAY_LIMITS),
        description="longest time an output may stay on, by output name; 'default' for others",
    )

    relays_without_journal: list[Name] = Field(
        default_factory=lambda: ["lights"],
        description=(
            "outputs switched on at their time even while the relay journal cannot record "
            "them (the entry follows once the database answers); any other output is then "
            "not switched on"
        ),
    )

    on_pause: Literal["stay", "home"] = Field(
        default="stay",
        description="where a camera goes when a pause (bbv pause) takes it from its tour",
    )

    alarm_hold_limit: PositiveDuration = Field(
        default=DEFAULT_ALARM_HOLD_LIMIT,
        description=(
            "longest time an alarm may hold its cameras: its hold: is refused over it, and "
            "an alarm held while: active ends at it if the OFF never comes"
        ),
    )

    @field_validator("relay_limits", mode="before")
    @classmethod
    def _merge_limits(cls, value: object) -> object:
        return _limits(value)


_MQTT_SCHEMES = {"mqtt": 1883, "mqtts": 8883}
_ENV_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_BROKER = re.compile(
    r"(?P<scheme>mqtts?)://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+)(?::(?P<port>[0-9]{1,5}))?/?"
)


def _topic_prefix(value: object) -> object:
    if value is None:
        return None
    if (
        not isinstance(value, str)
        or not value
        or value.startswith("/")
        or value.endswith("/")
        or "//" in value
        or any(ch in value for ch in "+#\0")
        or not value.isprintable()
    ):
        raise bbv_error(
            f"topic_prefix must be MQTT topic levels such as bbv/harbour (no +, #, leading, "
            f"trailing or doubled /), got {shown(value)}"
        )
    return value


def _env_name(value: object) -> object:
    if value is None:
        return None
    if not isinstance(value, str) or not _ENV_NAME.fullmatch(value):
        raise bbv_error(
            f"an environment variable name such as BBV_MQTT_PASSWORD, got {shown(value)}"
        )
    return value


EnvName = Annotated[str, BeforeValidator(_env_name)]


class MqttTls(_Model):
    """TLS to the broker (``mqtts://``): the CA to trust, a client certificate, checks."""

    ca_file: str | None = Field(default=None, description="CA bundle; none: the system's")
    cert_file: str | None = Field(default=None, description="client certificate (PEM)")
    key_file: str | None = Field(default=None, description="the client certificate's key")
    verify: bool = Field(default=True, description="check the broker's certificate and name")

    @model_validator(mode="after")
    def _pair(self) -> MqttTls:
        if self.key_file is not None and self.cert_file is None:
            raise bbv_error("tls.key_file needs tls.cert_file")
        return self


class Mqtt(_Model):
    """The engine's MQTT bridge: the broker, credentials by environment, the topics."""

    broker: str = Field(examples=["mqtt://127.0.0.1:1883", "mqtts://broker.lan:8883"])
    username_env: EnvName | None = Field(
        default=None, description="environment variable holding the user name"
    )
    password_env: EnvName | None = Field(
        default=None, description="environment variable holding the password"
    )
    tls: MqttTls | None = Field(default=None, description="TLS options (mqtts://)")
    topic_prefix: Annotated[str | None, BeforeValidator(_topic_prefix)] = Field(
        default=None, description="first topic levels; none: bbv/<site name>"
    )
    discovery: bool = Field(default=True, description="publish Home Assistant discovery")
    discovery_prefix: Annotated[str, BeforeValidator(_topic_prefix)] = "homeassistant"
    keepalive: PositiveDuration = Field(default=timedelta(seconds=30))
    button_pulse: PositiveDuration = Field(
        default=timedelta(seconds=5),
        description="how long a wash or wipe button keeps its output on (at most its limit)",
    )

    @field_validator("broker")
    @classmethod
    def _valid_broker(cls, value: str) -> str:
        parse_broker(value)
        return value

    @field_validator("keepalive")
    @classmethod
    def _keepalive_range(cls, value: timedelta) -> timedelta:
        if not timedelta(seconds=5) <= value <= timedelta(minutes=30):
            raise bbv_error(f"keepalive must be 5s to 30m, got {format_duration(value)}")
        return value

    @model_validator(mode="after")
    def _tls_scheme(self) -> Mqtt:
        if self.password_env is not None and self.username_env is None:
            raise bbv_error("password_env needs username_env (MQTT sends a password with a user)")
        if self.tls is not None and parse_broker(self.broker)[0] != "mqtts":
            raise bbv_error(f"tls options need an mqtts:// broker, not {self.broker}")
        return self

    @property
    def secure(self) -> bool:
        return parse_broker(self.broker)[0] == "mqtts"

    @property
    def host(self) -> str:
        return parse_broker(self.broker)[1]

    @property
    def port(self) -> int:
        return parse_broker(self.broker)[2]

    def prefix_for(self, site: str) -> str:
        return self.topic_prefix or f"bbv/{site}"


def parse_broker(url: str) -> tuple[str, str, int]:
    """``mqtt://host[:port]`` or ``mqtts://host[:port]`` -> (scheme, host, port)."""
    match = _BROKER.fullmatch(url) if isinstance(url, str) else None
    if match is None:
        raise bbv_error(
            "broker must be mqtt://HOST[:PORT] or mqtts://HOST[:PORT] (credentials come from "
            f"username_env and password_env), got {shown(url)}"
        )
    scheme, host, port = match["scheme"], match["host"].strip("[]"), match["port"]
    if port is not None and not 1 <= int(port) <= 65535:
        raise bbv_error(f"broker port must be 1-65535, in {shown(url)}")
    return scheme, host, _MQTT_SCHEMES[scheme] if port is None else int(port)


@lru_cache(maxsize=1)
def _zone_names() -> tuple[str, ...]:
    return tuple(sorted(available_timezones()))


class Site(_Model):
    """The whole installation: where it is, its lines and its cameras."""

    name: Name
    timezone: str = Field(examples=["Europe/London"])
    location: Location
    buses: dict[Name, Bus] = Field(min_length=1)
    cameras: dict[Name, Camera] = Field(min_length=1)
    defaults: Defaults = Field(default_factory=Defaults)
    mqtt: Mqtt | None = Field(default=None, description="the MQTT bridge; none: no bridge")

    @field_validator("timezone")
    @classmethod
    def _valid_zone(cls, value: str) -> str:
        try:
            ZoneInfo(value)
        except (ZoneInfoNotFoundError, ValueError):
            tip = suggest(value, _zone_names()) or "; use an IANA name such as Europe/London"
            raise bbv_error(f"unknown time zone {value!r}{tip}") from None
        return value

    @model_validator(mode="before")
    @classmethod
    def _only_bus(cls, data: Any) -> Any:
        # With one bus, cameras need not name it; filled in here so every stored
        # camera says where it is.
        if not isinstance(data, dict):
            return data
        buses, cameras = data.get("buses"), data.get("cameras")
        if isinstance(buses, dict) and len(buses) == 1 and isinstance(cameras, dict):
            only = next(iter(buses))
            cameras = {
                name: ({**cam, "bus": only} if isinstance(cam, dict) and "bus" not in cam else cam)
                for name, cam in cameras.items()
            }
            data = {**data, "cameras": cameras}
        return data

    @cached_property
    def place(self) -> Place:
        """Time zone and position, as the calendar wants them."""
        return Place(
            timezone=self.timezone,
            latitude=self.location.latitude,
            longitude=self.location.longitude,
            elevation=self.location.elevation,
        )

    @cached_property
    def zone(self) -> ZoneInfo:
        return ZoneInfo(self.timezone)

    def transit_of(self, camera: str) -> timedelta:
        own = self.cameras[camera].transit
        return self.defaults.transit if own is None else own

    def relay_limit(self, name: str | None) -> timedelta:
        """The longest on-time for an output called ``name`` (None: an unnamed output)."""
        limits = self.defaults.relay_limits
        if name is not None and name in limits:
            return limits[name]
        return limits.get("default", DEFAULT_RELAY_LIMITS["default"])


# --- steps --------------------------------------------------------------------------


class GotoStep(_Model):
    """Go to a preset and stay there: ``transit`` (the move) then ``dwell``."""

    verb: ClassVar[str] = "goto"
    goto: PresetRef
    dwell: Duration | None = Field(default=None, description="the routine's dwell if left out")
    transit: Duration | None = Field(default=None, description="the camera's transit if left out")

    def label(self) -> str:
        return f"goto {self.goto}"


class PatrolStep(_Model):
    """Run the receiver's own patrol 1 or 2 for a while, then stop it."""

    verb: ClassVar[str] = "patrol"
    patrol: PatrolNumber
    for_: PositiveDuration = Field(alias="for")

    def label(self) -> str:
        return f"patrol {self.patrol} for {format_duration(self.for_)}"


class AutopanStep(_Model):
    """Autopan for a while, then stop it."""

    verb: ClassVar[str] = "autopan"
    autopan: PositiveDuration

    def label(self) -> str:
        return f"autopan for {format_duration(self.autopan)}"


class MoveStep(_Model):
    """A manual move at given speeds for a while; always followed by a stop."""

    verb: ClassVar[str] = "move"
    move: Directions
    speed: Speed | None = None
    pan_speed: PanSpeed | None = None
    tilt_speed: TiltSpeed | None = None
    zoom_speed: ZoomSpeed | None = None
    for_: PositiveDuration = Field(alias="for")

    @model_validator(mode="after")
    def _one_speed(self) -> MoveStep:
        if self.speed is not None and (self.pan_speed is not None or self.tilt_speed is not None):
            raise bbv_error("give speed (both axes) or pan_speed/tilt_speed, not both")
        return self

    def label(self) -> str:
        return f"move {' '.join(self.move)} for {format_duration(self.for_)}"


class _RelayMixin:
    """What every relay step answers: which output, and for how long."""

    @property
    def output(self) -> int | str:
        raise NotImplementedError

    @property
    def duration(self) -> timedelta:
        raise NotImplementedError

    def label(self) -> str:
        return f"{self.output} on for {format_duration(self.duration)}"


class WashStep(_RelayMixin, _Model):
    verb: ClassVar[str] = "wash"
    wash: PositiveDuration

    @property
    def output(self) -> int | str:
        return "wash"

    @property
    def duration(self) -> timedelta:
        return self.wash


class WiperStep(_RelayMixin, _Model):
    verb: ClassVar[str] = "wiper"
    wiper: PositiveDuration

    @property
    def output(self) -> int | str:
        return "wiper"

    @property
    def duration(self) -> timedelta:
        return self.wiper


class LightsStep(_RelayMixin, _Model):
    verb: ClassVar[str] = "lights"
    lights: PositiveDuration

    @property
    def output(self) -> int | str:
        return "lights"

    @property
    def duration(self) -> timedelta:
        return self.lights


class AuxStep(_RelayMixin, _Model):
    """Any output by number (1-8) or by the name the site gives it."""

    verb: ClassVar[str] = "aux"
    aux: AuxRef
    for_: PositiveDuration = Field(alias="for")

    @property
    def output(self) -> int | str:
        return self.aux

    @property
    def duration(self) -> timedelta:
        return self.for_

    def label(self) -> str:
        name = f"aux {self.aux}" if isinstance(self.aux, int) else self.aux
        return f"{name} on for {format_duration(self.for_)}"


class WaitStep(_Model):
    verb: ClassVar[str] = "wait"
    wait: PositiveDuration

    def label(self) -> str:
        return f"wait {format_duration(self.wait)}"


RelayStep = WashStep | WiperStep | LightsStep | AuxStep
_STEP_TYPES: tuple[type[_Model], ...] = (
    GotoStep,
    PatrolStep,
    AutopanStep,
    MoveStep,
    WashStep,
    WiperStep,
    LightsStep,
    AuxStep,
    WaitStep,
)
STEP_VERBS: tuple[str, ...] = tuple(t.verb for t in _STEP_TYPES)  # type: ignore[attr-defined]


def _verbs_in(data: object) -> list[str]:
    if isinstance(data, BaseModel):
        return [str(getattr(data, "verb", ""))]
    if isinstance(data, Mapping):
        return [key for key in data if key in STEP_VERBS]
    return []


def _step_verb(data: object) -> str | None:
    verbs = _verbs_in(data)
    return verbs[0] if len(verbs) == 1 else None


def _check_step_shape(data: object) -> object:
    # Runs before the union picks a model, so a missing or doubled verb gets a message
    # that says what a step looks like instead of pydantic's tag error.
    if isinstance(data, BaseModel):
        return data
    if not isinstance(data, Mapping):
        raise bbv_error(f"a step is a mapping such as {{goto: 3, dwell: 10s}}, got {data!r}")
    verbs = _verbs_in(data)
    if len(verbs) > 1:
        raise bbv_error(
            f"one step per list item, found {' and '.join(verbs)}; start each step with '- '"
        )
    if not verbs:
        keys = [str(k) for k in data]
        hint = next((suggest(k, STEP_VERBS) for k in keys if suggest(k, STEP_VERBS)), "")
        raise bbv_error(
            f"a step needs one of {', '.join(STEP_VERBS)} (got {', '.join(keys) or 'nothing'})"
            f"{hint}"
        )
    return data


Step = (
    GotoStep
    | PatrolStep
    | AutopanStep
    | MoveStep
    | WashStep
    | WiperStep
    | LightsStep
    | AuxStep
    | WaitStep
)
# The key that is a verb picks the model; a plain union would try all nine and report
# nine errors for one typo.
_StepField = Annotated[
    Annotated[GotoStep, Tag("goto")]
    | Annotated[PatrolStep, Tag("patrol")]
    | Annotated[AutopanStep, Tag("autopan")]
    | Annotated[MoveStep, Tag("move")]
    | Annotated[WashStep, Tag("wash")]
    | Annotated[WiperStep, Tag("wiper")]
    | Annotated[LightsStep, Tag("lights")]
    | Annotated[AuxStep, Tag("aux")]
    | Annotated[WaitStep, Tag("wait")],
    Discriminator(_step_verb),
    BeforeValidator(_check_step_shape),
]


# --- routines: tours, maintenance jobs, relay schedules ---------------------------------


class _RoutineBase(_Model):
    name: Name
    description: str = ""
    cameras: CameraSet
    schedule: Schedule
    priority: Priority = 0


class StepRoutine(_RoutineBase):
    """What tours and maintenance jobs share: steps and how to go through them."""

    kind: ClassVar[Literal["tour", "job"]]
    steps: tuple[_StepField, ...] = Field(min_length=1)
    # validate_default: the rules on repeat need the schedule, even when repeat is left out.
    repeat: RepeatField = Field(default="forever", validate_default=True)
    random: bool = Field(default=False, description="shuffle the steps each round")
    direction: Literal["forward", "backward", "alternate"] = "forward"
    dwell: Duration = Field(default=timedelta(seconds=10), description="dwell of goto steps")
    jitter: Duration = Field(default=timedelta(0), description="dwell varies by up to +/- this")
    stagger: Duration = Field(default=timedelta(0), description="start of each next camera")
    end: EndPosition = "home"
    seed: int | None = Field(default=None, description="from name and start time if left out")

    @field_validator("repeat")
    @classmethod
    def _bounded(cls, value: object, info: ValidationInfo) -> object:
        schedule = info.data.get("schedule")
        if value == "forever" and isinstance(schedule, Schedule) and schedule.kind == "trigger":
            raise bbv_error(
                "repeat forever needs a window schedule to end it; give a number of rounds "
                "(repeat: 3) or a duration (repeat: 20m)"
            )
        return value

    @field_validator("direction")
    @classmethod
    def _not_random(cls, value: str, info: ValidationInfo) -> str:
        if value != "forward" and info.data.get("random"):
            raise bbv_error(f"random order has no direction; drop direction: {value}")
        return value


class Tour(StepRoutine):
    """A camera tour: runs through its steps while its window is open."""

    kind: ClassVar[Literal["tour", "job"]] = "tour"


class MaintenanceJob(StepRoutine):
    """A maintenance job (wash cycle, wiper sweep): once per trigger, then back."""

    kind: ClassVar[Literal["tour", "job"]] = "job"
    type: Literal["maintenance"] = "maintenance"
    repeat: RepeatField = Field(default=1, validate_default=True)
    end: EndPosition = "return"


class RelayJob(_RoutineBase):
    """An output held on through each window (or for ``for`` after each trigger)."""

    kind: ClassVar[Literal["tour", "job"]] = "job"
    type: Literal["relay"] = "relay"
    aux: AuxRef
    for_: PositiveDuration | None = Field(default=None, alias="for", validate_default=True)
    stagger: Duration = Field(default=timedelta(0), description="start of each next camera")

    @field_validator("for_")
    @classmethod
    def _for_or_window(cls, value: timedelta | None, info: ValidationInfo) -> timedelta | None:
        schedule = info.data.get("schedule")
        if isinstance(schedule, Schedule):
            if schedule.kind == "window" and value is not None:
                raise bbv_error("for: is for trigger schedules; a window already says how long")
            if schedule.kind == "trigger" and value is None:
                raise bbv_error("a relay on a trigger schedule needs for: (how long it stays on)")
        return value

    def label(self) -> str:
        name = f"aux {self.aux}" if isinstance(self.aux, int) else self.aux
        return f"{name} on"


Job = Annotated[MaintenanceJob | RelayJob, Field(discriminator="type")]
Routine = Tour | MaintenanceJob | RelayJob
JOB_ADAPTER: TypeAdapter[MaintenanceJob | RelayJob] = TypeAdapter(Job)


# --- alarms: presets on events ---------------------------------------------------------


def topic_problem(topic: str) -> str | None:
    """Why ``topic`` is not an MQTT topic filter one may subscribe to (None: it is one).

    MQTT 3.1.1 section 4.7: UTF-8, 1-65535 bytes, no NUL; ``+`` stands alone in its
    level and ``#`` stands alone in the last level.
    """
    if not topic:
        return "an MQTT topic cannot be empty"
    if "\x00" in topic:
        return "an MQTT topic cannot hold a NUL character"
    try:
        size = len(topic.encode("utf-8"))
    except UnicodeEncodeError:
        return "an MQTT topic must be UTF-8 text"
    if size > 65535:
        return f"an MQTT topic is at most 65535 bytes, got {size}"
    levels = topic.split("/")
    for index, level in enumerate(levels):
        if "+" in level and level != "+":
            return f"'+' must be a whole level of the topic (a/+/c), not part of {level!r}"
        if "#" in level and level != "#":
            return f"'#' must be a whole level of the topic (a/b/#), not part of {level!r}"
        if level == "#" and index != len(levels) - 1:
            return "'#' must be the last level of the topic (a/b/#)"
    return None


def _topic(value: object) -> str:
    if not isinstance(value, str):
        raise bbv_error(f"an MQTT topic is text such as site/alarms/gate-pir, got {value!r}")
    problem = topic_problem(value)
    if problem is not None:
        raise bbv_error(f"{problem}: {value!r}")
    return value


def _payload(value: object) -> str:
    # YAML reads 1 or true as numbers and booleans; a payload is the text on the wire.
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return str(value)
    if not isinstance(value, str):
        raise bbv_error(f'a payload is text such as "ON", got {value!r}')
    return value


Topic = Annotated[str, BeforeValidator(_topic)]
Payload = Annotated[str, BeforeValidator(_payload)]


class AlarmSource(_Model):
    """What fires an alarm: an MQTT topic (its payloads ON and OFF) or a named event."""

    mqtt: Topic | None = Field(default=None, examples=["site/alarms/gate-pir"])
    event: Name | None = Field(
        default=None, description="fired by POST /events/NAME or bbv event NAME"
    )
    payload: Payload | None = Field(default=None, description="the ON payload; ON if left out")
    off: Payload | None = Field(default=None, description="the OFF payload (while: active)")

    @model_validator(mode="after")
    def _one_source(self) -> AlarmSource:
        if (self.mqtt is None) == (self.event is None):
            raise bbv_error(
                "on: needs exactly one of mqtt: (a topic) or event: (a name), "
                + ("not both" if self.mqtt is not None else "got neither")
            )
        if self.event is not None and (self.payload is not None or self.off is not None):
            raise bbv_error(
                "payload: and off: are for mqtt:; an event is switched off by "
                "bbv event NAME --off or POST /events/NAME {state: off}"
            )
        if self.payload is not None and self.payload == self.off:
            raise bbv_error(f"payload and off are both {self.payload!r}; give two payloads")
        return self

    @property
    def on_payload(self) -> str:
        return "ON" if self.payload is None else self.payload

    @property
    def has_off(self) -> bool:
        """Whether something can say the alarm is over (an event's --off always can)."""
        return self.event is not None or self.off is not None

    def describe(self) -> str:
        if self.event is not None:
            return f"on event {self.event}"
        return f"on mqtt {self.mqtt} = {self.on_payload}"


class Alarm(_Model):
    """Cameras to presets while an event is on: held for ``hold`` or ``while: active``."""

    name: Name
    description: str = ""
    on: AlarmSource
    cameras: CameraSet
    goto: PresetRef | dict[Name, PresetRef] = Field(
        description="one preset for every camera, or a preset per camera"
    )
    hold: PositiveDuration | None = Field(
        default=None, description="how long the cameras stay; with while: active, the cap"
    )
    while_: Literal["active"] | None = Field(
        default=None, alias="while", description="hold until the OFF event (capped by hold)"
    )
    retrigger: Literal["extend", "restart", "ignore"] = Field(
        default="extend",
        description=(
            "a repeat while active: extend (the hold runs on from it), restart (goto again, "
            "the hold from it) or ignore"
        ),
    )
    rank: Literal["below-manual", "above-manual"] = Field(
        default="below-manual", description="above-manual: operators cannot take the cameras"
    )

    @model_validator(mode="after")
    def _how_long(self) -> Alarm:
        if self.hold is None and self.while_ is None:
            raise bbv_error("an alarm needs hold: (how long, such as 2m) or while: active")
        if self.while_ is not None and not self.on.has_off:
            raise bbv_error(
                'while: active needs an OFF: give on: an off: payload (off: "OFF") or use '
                "hold: instead"
            )
        return self

    def preset_for(self, camera: str) -> int | str | None:
        """The preset ``camera`` goes to (None: the per-camera goto leaves it out)."""
        if isinstance(self.goto, dict):
            return self.goto.get(camera)
        return self.goto

    def describe(self) -> str:
        how = "while active" if self.while_ else f"for {format_duration(self.hold or timedelta())}"
        return f"{self.on.describe()}, {how}"


# --- the validated whole --------------------------------------------------------------


@dataclass(frozen=True)
class Mark:
    """A place in a file: 1-based line and column."""

    line: int
    column: int


@dataclass(frozen=True)
class Origin:
    """Where a definition came from: its file and the marks of every key and value in it."""

    file: str
    values: Mapping[tuple[str | int, ...], Mark] = field(default_factory=dict)
    keys: Mapping[tuple[str | int, ...], Mark] = field(default_factory=dict)


DefinitionKind = Literal["site", "tour", "job", "relay", "alarm"]


def definition_kind(routine: Routine) -> DefinitionKind:
    """How a routine is stored and named in every command: tour, job or relay."""
    return "relay" if isinstance(routine, RelayJob) else routine.kind


@dataclass(frozen=True)
class Definition:
    """One stored unit: a site, a tour or a job, as a JSON-able document.

    ``document`` is ``model_dump(mode="json")`` of the model; a store keeps it and
    :func:`scheduler.tour.loader.bundle_from_documents` validates it again.
    ``cameras`` are the names the definition drives (every camera for the site) and
    ``schedule`` is a one-line summary for listings.
    """

    kind: DefinitionKind
    name: str
    document: dict[str, Any]
    cameras: list[str]
    schedule: str
    enabled: bool = True


@dataclass(frozen=True)
class Bundle:
    """A validated site with its tours and jobs (relay schedules are jobs), and alarms.

    Alarms are no routines (no schedule, no steps): :meth:`routines` leaves them out.
    ``origins`` maps ``("site", "")``, ``("tours", name)``, ``("jobs", name)``,
    ``("relays", name)`` or ``("alarms", name)`` to where each came from, for messages;
    it is empty for a bundle built from stored documents.
    """

    site: Site
    tours: Mapping[str, Tour] = field(default_factory=dict)
    jobs: Mapping[str, MaintenanceJob | RelayJob] = field(default_factory=dict)
    origins: Mapping[tuple[str, str], Origin] = field(default_factory=dict)
    alarms: Mapping[str, Alarm] = field(default_factory=dict)

    def routines(self) -> list[Routine]:
        """Tours, then jobs, each in the order they were defined."""
        return [*self.tours.values(), *self.jobs.values()]

    def routine(self, name: str) -> Routine:
        if name in self.tours:
            return self.tours[name]
        return self.jobs[name]

    def cameras_of(self, routine: Routine | Alarm) -> list[str]:
        """The camera names a routine or alarm drives, in its order (``all``: the site's)."""
        if routine.cameras == "all":
            return list(self.site.cameras)
        return [name for name in routine.cameras if name in self.site.cameras]

    def definitions(self) -> list[Definition]:
        """One :class:`Definition` per site, tour, job and alarm, as a store keeps them."""
        from scheduler.tour.documents import definitions

        return definitions(self)


def section_of(routine: Routine) -> Literal["tours", "jobs", "relays"]:
    """The top-level key a routine is written under."""
    if isinstance(routine, Tour):
        return "tours"
    return "relays" if isinstance(routine, RelayJob) else "jobs"
