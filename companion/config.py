"""The service's configuration: one YAML file, validated once into frozen objects.

``load_config(path)`` reads the file with the bounded YAML loader (:mod:`yamlbounds`: a regular
file of at most 256 KiB, no alias bombs, no duplicate keys at any depth, bounded nesting and integer
length) and validates it into a :class:`ServiceConfig`. Any problem (missing file, YAML syntax, a
bound, unknown key, wrong type, value out of range) raises :class:`~companion.errors.ConfigError`
whose message names the file, the key (dotted path) and what is allowed, and is at most
:data:`MAX_ERROR_CHARS` long. A config that does not validate never reaches the vehicle.

The ``camera``, ``evidence`` and ``controller`` sections belong to their modules
(``companion.camera``, ``companion.evidence``, ``companion.controller``); the service composes them
here. The other sections are the service's own and are documented field by field below and in
``config/companion.yaml``.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from companion.config_file import read_config_file
from companion.errors import ConfigError
from companion.sections import (
    CameraConfig,
    ControllerConfig,
    EvidenceConfig,
    RecorderConfig,
    default_camera,
    default_evidence,
)
from yamlbounds import shorten

__all__ = [
    "BehaviourConfig",
    "ControlSocketConfig",
    "EscalationAction",
    "EvidenceLossConfig",
    "FailsafeAuditConfig",
    "FreshnessConfig",
    "LinkConfig",
    "LoopConfig",
    "SafetyConfig",
    "ServiceConfig",
    "SigningConfig",
    "SuppressionConfig",
    "format_validation_error",
    "load_config",
    "read_config_file",
    "parse_config",
]

_FROZEN = ConfigDict(frozen=True, extra="forbid")

#: An error message is cut to this length; at most :data:`MAX_ERROR_LINES` problems are listed.
MAX_ERROR_CHARS = 4000
MAX_ERROR_LINES = 20

_ADDRESS_RE = re.compile(
    r"^(udpin://[^:/\s]+:\d{1,5}|udpout://[^:/\s]+:\d{1,5}|tcpout://[^:/\s]+:\d{1,5}"
    r"|tcpin://[^:/\s]+:\d{1,5}|serial://[^:\s]+(:\d+)?)$"
)


class FailsafeAuditConfig(BaseModel):
    """What the autopilot's own failsafe parameters must say before the service arms.

    PX4: ``COM_OF_LOSS_T`` (offboard loss timeout, s) at most ``px4_max_offboard_loss_s``;
    ``COM_OBL_RC_ACT`` (action on offboard loss) one of ``px4_allowed_offboard_loss_actions``;
    ``COM_RC_OVERRIDE`` bit 1 (sticks override offboard) set when ``px4_require_stick_override``.
    ArduPilot: ``GUID_TIMEOUT`` (s) at most ``ardupilot_max_guided_timeout_s``; when
    ``ardupilot_require_fence``, ``FENCE_ENABLE`` = 1, ``FENCE_TYPE`` with the circle bit (2),
    ``FENCE_ACTION`` not 0 (report only) and ``FENCE_RADIUS`` at least the service's geofence
    radius (the autopilot's fence is the outer backstop of ours); ``FS_GCS_ENABLE`` one of
    ``ardupilot_allowed_gcs_failsafe``.
    Both: the altitude the autopilot's own return climbs to (PX4 ``RTL_RETURN_ALT`` m, ArduPilot
    ``RTL_ALT`` cm) at most ``max_return_altitude_m`` (default: ``safety.altitude_ceiling_m``).
    PX4's ``COM_OBL_RC_ACT`` 0-2 need RC: without it the offboard-loss failsafe is Return.
    """

    model_config = _FROZEN

    enabled: bool = True
    px4_max_offboard_loss_s: float = Field(2.0, gt=0.0, le=10.0)
    px4_allowed_offboard_loss_actions: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
    px4_require_stick_override: bool = False
    ardupilot_max_guided_timeout_s: float = Field(3.0, gt=0.0, le=10.0)
    ardupilot_require_fence: bool = False
    ardupilot_allowed_gcs_failsafe: tuple[int, ...] = (0, 1, 3, 4, 5, 6, 7)
    #: At most ``safety.altitude_ceiling_m`` (checked when the service config is loaded; the
    #: default is the ceiling's default). None: not audited (only for standalone audits).
    max_return_altitude_m: float | None = Field(30.0, gt=0.0, le=1000.0)


# --------------------------------------------------------------------------------------------
# The autopilot link's defences (companion.vehicle.relay, companion.vehicle.signing)
# --------------------------------------------------------------------------------------------


class SigningConfig(BaseModel):
    """MAVLink 2 message signing on the autopilot link (off while ``key_file`` is null).

    ``key_file``: the 32-byte secret (64 hex digits; ``companion signing keygen``), owned by the
    service's user and readable by nobody else (mode 0600/0400; anything else is refused). Put
    the same key on the autopilot with ``companion signing provision``. ``timestamp_file``: where
    the signing timestamp is persisted (never reused across restarts; default: the key file's
    path + ``.timestamp``; must be writable). ``allow_unsigned``: message names accepted unsigned
    from the autopilot's link (a telemetry radio injects RADIO_STATUS and cannot sign).
    ``link_id``: the link id in our signatures.
    """

    model_config = _FROZEN

    key_file: Path | None = None
    timestamp_file: Path | None = None
    allow_unsigned: tuple[str, ...] = ("RADIO_STATUS", "RADIO")
    link_id: int = Field(0, ge=0, le=255)

    @field_validator("allow_unsigned")
    @classmethod
    def _known_messages(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        known = {c.msgname for c in mavlink.mavlink_map.values()}
        unknown = [name for name in value if name not in known]
        if unknown:
            raise ValueError(
                f"unknown MAVLink message name(s) {', '.join(unknown)}; allowed: names of the "
                "ardupilotmega dialect, e.g. RADIO_STATUS, RADIO"
            )
        return value

    def timestamp_path(self) -> Path:
        """Where the signing timestamps persist (``timestamp_file``, default next to the key).
        ConfigError when ``key_file`` is not set (signing off: there are no timestamps)."""
        if self.key_file is None:
            raise ConfigError(
                "link.signing.key_file is not set (signing is off), so there is no "
                "timestamp file; allowed: set key_file to the signing key's path"
            )
        if self.timestamp_file is not None:
            return self.timestamp_file
        return self.key_file.with_name(self.key_file.name + ".timestamp")


def _check_link_security(link: LinkConfig) -> None:
    """Cross-checks of ``link.relay``, ``link.allowed_source`` and ``link.signing``."""
    relayed = link.address.split("://", 1)[0] in ("udpin", "udpout", "tcpout")
    if link.allowed_source is not None:
        host, sep, port = link.allowed_source.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(
                f"allowed_source {link.allowed_source!r} is not HOST:PORT (the autopilot's "
                "source address, e.g. 127.0.0.1:14580); allowed: null (lock onto the first "
                "autopilot heard) or HOST:PORT"
            )
        if not (link.relay and link.address.startswith("udpin://")):
            raise ValueError(
                "allowed_source needs link.relay: true and a udpin:// address (for udpout:// "
                "and tcpout:// the relay believes only the address it connects to)"
            )
    if link.signing.key_file is not None and not (link.relay and relayed):
        raise ValueError(
            f"signing needs the relay on a udpin://, udpout:// or tcpout:// link (link.relay: "
            f"true); {link.address!r} with relay {link.relay} cannot be signed (MAVSDK has no "
            "signing)"
        )


class LinkConfig(BaseModel):
    """The MAVSDK link to the autopilot."""

    model_config = _FROZEN

    address: str = "udpin://127.0.0.1:14540"
    connect_timeout_s: float = Field(10.0, gt=0.0, le=300.0)
    health_timeout_s: float = Field(60.0, gt=0.0, le=600.0)
    command_timeout_s: float = Field(5.0, gt=0.0, le=60.0)
    arm_timeout_s: float = Field(60.0, gt=0.0, le=600.0)
    takeoff_altitude_m: float = Field(5.0, ge=1.0, le=120.0)
    takeoff_timeout_s: float = Field(30.0, gt=0.0, le=300.0)
    offboard_prestream_s: float = Field(1.5, gt=1.0, le=5.0)
    mode_confirm_timeout_s: float = Field(3.0, gt=0.0, le=30.0)
    telemetry_rate_hz: float = Field(20.0, ge=1.0, le=100.0)
    telemetry_slow_rate_hz: float = Field(2.0, ge=0.2, le=20.0)
    require_home: bool = True
    dry_run: bool = False
    audit: FailsafeAuditConfig = FailsafeAuditConfig()
    # Where north/east/altitude (envelope, geofence, target suppression) come from. global: GPS
    # (GLOBAL_POSITION_INT relative to HOME_POSITION); arming waits for a global fix and home.
    # local: the autopilot's local frame (LOCAL_POSITION_NED, vision / motion capture / flow),
    # relative to where the vehicle armed; arming waits for local position only (no fix, no
    # home needed: GPS-denied flight). One switch, so the frame and the arming check agree.
    position_source: Literal["global", "local"] = "global"
    # The link's defences (see SigningConfig and companion.vehicle.relay): MAVSDK connects to a
    # filtering relay that locks onto the autopilot's source (udpin/udpout/tcpout links).
    relay: bool = True
    allowed_source: str | None = None
    signing: SigningConfig = SigningConfig()

    @model_validator(mode="after")
    def _security(self) -> LinkConfig:
        _check_link_security(self)
        return self

    @field_validator("address")
    @classmethod
    def _check_address(cls, value: str) -> str:
        if value.startswith("udp://"):
            raise ValueError(
                f"{value!r}: 'udp://' means an OUTGOING connection in MAVSDK; to listen for a "
                "vehicle use udpin://HOST:PORT, e.g. udpin://127.0.0.1:14540"
            )
        if value.startswith("udpin://:"):
            raise ValueError(f"{value!r}: the host must not be empty, e.g. udpin://0.0.0.0:14540")
        if not _ADDRESS_RE.match(value):
            raise ValueError(
                f"{value!r} is not a link address; allowed: udpin://HOST:PORT, udpout://HOST:PORT, "
                "tcpout://HOST:PORT, serial:///dev/DEVICE:BAUD"
            )
        return value


class LoopConfig(BaseModel):
    """The control loop: a fixed setpoint rate, independent of the camera."""

    model_config = _FROZEN

    setpoint_rate_hz: float = Field(20.0, ge=2.0, le=100.0)


class EscalationAction(enum.StrEnum):
    """What follows a hold that lasted too long."""

    LAND = "land"
    RETURN = "return"


class FreshnessConfig(BaseModel):
    """The end-to-end freshness deadline (frame capture to setpoint) and its escalation.

    A setpoint whose frame is older than ``deadline_s`` (or whose telemetry is older than
    ``telemetry_deadline_s``) becomes zero velocity at once; after ``hold_after_s`` of staleness the
    service leaves offboard into hold; ``escalate_after_s`` after that it commands ``escalate_to``.
    """

    model_config = _FROZEN

    deadline_s: float = Field(0.3, gt=0.0, le=5.0)
    telemetry_deadline_s: float = Field(1.0, gt=0.0, le=10.0)
    hold_after_s: float = Field(1.0, ge=0.0, le=30.0)
    escalate_after_s: float = Field(10.0, ge=0.0, le=600.0)
    escalate_to: EscalationAction = EscalationAction.LAND


class SafetyConfig(BaseModel):
    """The safety envelope: limits on every setpoint, enforced from telemetry."""

    model_config = _FROZEN

    max_speed_m_s: float = Field(3.0, gt=0.0, le=20.0)
    max_vertical_speed_m_s: float = Field(1.0, gt=0.0, le=5.0)
    max_yaw_rate_deg_s: float = Field(45.0, gt=0.0, le=360.0)
    altitude_floor_m: float = Field(2.0, ge=0.0, le=500.0)
    altitude_ceiling_m: float = Field(30.0, gt=0.0, le=500.0)
    geofence_radius_m: float = Field(50.0, gt=0.0, le=10000.0)
    recovery_speed_m_s: float = Field(0.5, gt=0.0, le=5.0)

    @model_validator(mode="after")
    def _floor_below_ceiling(self) -> SafetyConfig:
        if self.altitude_floor_m >= self.altitude_ceiling_m:
            raise ValueError(
                f"altitude_floor_m ({self.altitude_floor_m}) must be below altitude_ceiling_m "
                f"({self.altitude_ceiling_m})"
            )
        return self


class EvidenceLossConfig(BaseModel):
    """What happens when the view holds no target evidence.

    For up to ``memory_s`` the controller's own output is used (the neural state decays slowly,
    so a short dropout keeps the chosen direction); after that the service commands ``action``:
    ``hover`` (zero velocity) or ``search`` (turn in place at ``search_yaw_rate_deg_s``).
    ``search`` is the default because sequential navigation (``on_reached: next``) needs it:
    after a reached target is suppressed the next one is often outside the view, and ``hover``
    would wait there for ever.
    """

    model_config = _FROZEN

    memory_s: float = Field(1.0, ge=0.0, le=30.0)
    action: Literal["hover", "search"] = "search"
    search_yaw_rate_deg_s: float = Field(15.0, ge=0.0, le=90.0)


class SuppressionConfig(BaseModel):
    """How a reached target is hidden from the controller for ``duration_s``.

    At arrival the target is right in front of the vehicle, so its world position is estimated as
    ``ahead_m`` ahead of the vehicle's position (telemetry, NED) along the direction it was flying
    (heading + bearing of the chosen direction). Every frame, from wherever the vehicle is now,
    the evidence columns that look at the disc of ``radius_m`` around that position are zeroed
    before the controller sees them (bearing to it, plus or minus ``asin(radius / distance)``;
    from inside the disc, the whole view). With no position fix at arrival or now, the yaw sector
    of ``half_width_deg`` around the stored world bearing is hidden instead. The columns'
    bearings come from ``controller.hfov_deg`` (pinhole).
    """

    model_config = _FROZEN

    duration_s: float = Field(30.0, ge=0.0, le=3600.0)
    half_width_deg: float = Field(30.0, gt=0.0, le=180.0)
    radius_m: float = Field(1.5, gt=0.0, le=50.0)
    ahead_m: float = Field(1.0, ge=0.0, le=20.0)


class BehaviourConfig(BaseModel):
    """Target reached, local avoidance and sequential navigation.

    A target counts as reached when ``target_share`` (fraction of the view that is target) is at
    least ``reached_share``. The vehicle then stops for ``stop_s``, turns away by
    ``turn_away_deg`` at ``turn_rate_deg_s`` and, per ``on_reached``: ``next`` seeks the next
    target with the reached one suppressed, ``hold`` stops the mission and holds, ``land`` lands.

    With ``next``, after the turn the vehicle moves off (flies forward, where the camera looks,
    at ``move_off_speed_m_s``) until it is ``move_off_m`` from the reached target's estimated
    position (``suppression``), so that it is out of the hidden disc before it seeks again;
    ``move_off_m`` must therefore exceed ``suppression.radius_m``.
    """

    model_config = _FROZEN

    reached_share: float = Field(0.5, gt=0.0, le=1.0)
    stop_s: float = Field(1.0, ge=0.0, le=30.0)
    turn_away_deg: float = Field(90.0, ge=0.0, le=180.0)
    turn_rate_deg_s: float = Field(30.0, gt=0.0, le=180.0)
    move_off_m: float = Field(2.5, gt=0.0, le=50.0)
    move_off_speed_m_s: float = Field(1.0, gt=0.0, le=5.0)
    on_reached: Literal["next", "hold", "land"] = "next"
    suppression: SuppressionConfig = SuppressionConfig()
    evidence_loss: EvidenceLossConfig = EvidenceLossConfig()

    @model_validator(mode="after")
    def _move_off_leaves_the_hidden_disc(self) -> BehaviourConfig:
        if self.move_off_m <= self.suppression.radius_m:
            raise ValueError(
                f"move_off_m ({self.move_off_m}) must exceed suppression.radius_m "
                f"({self.suppression.radius_m}): inside that disc the whole view is hidden"
            )
        return self


class ControlSocketConfig(BaseModel):
    """The local control socket that the CLI's flight commands use.

    At most ``max_clients`` connections (lowered at start to fit the process's open-file limit);
    a connection that sends nothing for ``idle_timeout_s`` is closed; the client driving the
    vehicle loses that role ``driver_lease_s`` after its last driving command (``land``,
    ``return`` and ``stop`` are accepted from every client anyway). Requests other than driving
    commands, over all clients, are served at most ``max_requests_per_s`` (in arrival order).
    """

    model_config = _FROZEN

    path: Path = Path("/run/companion/control.sock")
    mode: int = Field(0o660, ge=0, le=0o777)
    enabled: bool = True
    max_clients: int = Field(1000, ge=1, le=100000)
    idle_timeout_s: float = Field(30.0, gt=0.0, le=86400.0)
    driver_lease_s: float = Field(10.0, gt=0.0, le=3600.0)
    max_requests_per_s: float = Field(200.0, gt=0.0, le=100000.0)

    @field_validator("mode", mode="before")
    @classmethod
    def _parse_mode(cls, value: Any) -> Any:
        if isinstance(value, str):
            try:
                return int(value, 8)
            except ValueError as exc:
                raise ValueError(f"{value!r} is not an octal permission like '0660'") from exc
        return value

    @field_validator("mode")
    @classmethod
    def _no_world_access(cls, value: int) -> int:
        if value & 0o007:
            raise ValueError(
                f"{oct(value)} lets every local user drive the vehicle; allowed: user and group "
                "bits only, e.g. 0660 or 0600"
            )
        return value


class ServiceConfig(BaseModel):
    """The whole service configuration (one YAML file)."""

    model_config = _FROZEN

    camera: CameraConfig = Field(default_factory=default_camera)
    evidence: EvidenceConfig = Field(default_factory=default_evidence)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    link: LinkConfig = LinkConfig()
    loop: LoopConfig = LoopConfig()
    freshness: FreshnessConfig = FreshnessConfig()
    safety: SafetyConfig = SafetyConfig()
    behaviour: BehaviourConfig = BehaviourConfig()
    recorder: RecorderConfig = Field(default_factory=RecorderConfig)
    control_socket: ControlSocketConfig = ControlSocketConfig()

    @model_validator(mode="after")
    def _cross_checks(self) -> ServiceConfig:
        size = getattr(self.camera, "expected_size", None)
        ctrl = self.controller
        if size is not None and size != (ctrl.evidence_width, ctrl.evidence_height):
            raise ValueError(
                f"camera size {size[0]} x {size[1]} (camera.width_px x camera.height_px) must "
                f"equal the controller's evidence size {ctrl.evidence_width} x "
                f"{ctrl.evidence_height} (controller.evidence_width x controller.evidence_height)"
            )
        period_s = 1.0 / self.loop.setpoint_rate_hz
        if self.freshness.deadline_s < period_s:
            raise ValueError(
                f"freshness.deadline_s ({self.freshness.deadline_s}) is shorter than one setpoint "
                f"period ({period_s:.3f} s at loop.setpoint_rate_hz={self.loop.setpoint_rate_hz})"
            )
        if self.link.takeoff_altitude_m <= self.safety.altitude_floor_m:
            raise ValueError(
                f"link.takeoff_altitude_m ({self.link.takeoff_altitude_m}) must be above "
                f"safety.altitude_floor_m ({self.safety.altitude_floor_m})"
            )
        if self.link.takeoff_altitude_m >= self.safety.altitude_ceiling_m:
            raise ValueError(
                f"link.takeoff_altitude_m ({self.link.takeoff_altitude_m}) must be below "
                f"safety.altitude_ceiling_m ({self.safety.altitude_ceiling_m})"
            )
        # The autopilot's own return (failsafe or `companion return`) must stay under our ceiling.
        max_return_m = self.link.audit.max_return_altitude_m
        ceiling_m = self.safety.altitude_ceiling_m
        if max_return_m is None or max_return_m > ceiling_m:
            raise ValueError(
                f"link.audit.max_return_altitude_m ({max_return_m}) must be a number of metres "
                f"at most safety.altitude_ceiling_m ({ceiling_m}): the altitude the autopilot's "
                "own return climbs to is audited against it"
            )
        return self


# --------------------------------------------------------------------------------------------
# Loading and error messages
# --------------------------------------------------------------------------------------------


def _camera_models() -> dict[str, type[BaseModel]]:
    from companion.camera.registry import camera_config_models

    return dict(camera_config_models())


def _describe_constraint(err: Mapping[str, Any]) -> str:
    ctx = err.get("ctx") or {}
    kind = err.get("type", "")
    bounds = {
        "greater_than": "> {gt}",
        "greater_than_equal": ">= {ge}",
        "less_than": "< {lt}",
        "less_than_equal": "<= {le}",
    }
    if kind in bounds:
        return "allowed: " + bounds[kind].format(**ctx)
    if kind == "literal_error" or kind == "enum":
        return f"allowed: {ctx.get('expected', '')}"
    return ""


def _field_range(model: type[BaseModel], loc: tuple[Any, ...]) -> str:
    """The full allowed range of the field at ``loc`` (both bounds), or "" when unknown."""
    current: Any = model
    info = None
    for part in loc:
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return ""
        info = current.model_fields.get(str(part))
        if info is None:
            return ""
        current = info.annotation
    if info is None:
        return ""
    lower = upper = None
    for meta in info.metadata:
        for name, sign in (("gt", ">"), ("ge", ">=")):
            if getattr(meta, name, None) is not None:
                lower = f"{sign} {getattr(meta, name)}"
        for name, sign in (("lt", "<"), ("le", "<=")):
            if getattr(meta, name, None) is not None:
                upper = f"{sign} {getattr(meta, name)}"
    if lower and upper:
        return f"allowed: {lower} and {upper}"
    return f"allowed: {lower or upper}" if (lower or upper) else ""


def _allowed_keys(model: type[BaseModel], loc: tuple[Any, ...]) -> list[str]:
    current: Any = model
    for part in loc:
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return []
        info = current.model_fields.get(str(part))
        if info is None:
            return []
        current = info.annotation
    if isinstance(current, type) and issubclass(current, BaseModel):
        return sorted(current.model_fields)
    return []


def format_validation_error(source: str, exc: ValidationError) -> str:
    """Turn pydantic's error into lines naming the file, the dotted key and what is allowed."""
    lines = [f"{source}: invalid configuration ({exc.error_count()} problem(s)):"]
    errors = exc.errors()
    for err in errors[:MAX_ERROR_LINES]:
        loc = tuple(err["loc"])
        if len(loc) > 1 and loc[0] == "camera" and loc[1] in _camera_models():
            loc = ("camera",) + loc[2:]  # drop pydantic's union tag from the key path
        key = ".".join(str(p) for p in loc) or "(top level)"
        kind = err["type"]
        if kind == "extra_forbidden":
            allowed = _allowed_keys(ServiceConfig, loc[:-1])
            tag = err["loc"][1] if loc[0] == "camera" and len(err["loc"]) > 2 else None
            if tag in _camera_models():
                allowed = _allowed_keys(_camera_models()[tag], loc[1:-1])
            hint = f"allowed keys here: {', '.join(allowed)}" if allowed else ""
            lines.append(f"  {key}: unknown key; {hint}".rstrip("; "))
            continue
        message = err["msg"]
        if message.startswith("Value error, "):
            message = message[len("Value error, ") :]
        hint = _field_range(ServiceConfig, loc) or _describe_constraint(err)
        given = err.get("input")
        shown = "" if isinstance(given, dict) else f" (got {shorten(repr(given), 100)})"
        lines.append(shorten(f"  {key}: {message}{shown}", 400) + (f"; {hint}" if hint else ""))
    if len(errors) > MAX_ERROR_LINES:
        lines.append(f"  ... and {len(errors) - MAX_ERROR_LINES} more problem(s) not shown")
    return shorten("\n".join(lines), MAX_ERROR_CHARS)


def parse_config(data: Any, source: str = "<config>") -> ServiceConfig:
    """Validate an already-parsed mapping; ``source`` names it in error messages."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"{source}: the top level must be a mapping of sections (camera, link, ...), "
            f"got {type(data).__name__}"
        )
    try:
        config = ServiceConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(source, exc)) from None
    _check_finite(config, source)
    return config


def _check_finite(model: BaseModel, source: str, prefix: str = "") -> None:
    for name in type(model).model_fields:
        value = getattr(model, name)
        key = f"{prefix}{name}"
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{source}: {key}: must be a finite number (got {value})")
        if isinstance(value, BaseModel):
            _check_finite(value, source, key + ".")


LINK_ENV = "COMPANION_LINK"


def _with_overrides(
    data: Any, source: str, link: str | None, dry_run: bool | None
) -> tuple[Any, str]:
    """``data`` with the command line's and the environment's link settings applied (a bad
    top level or link section is left for :func:`parse_config` to report)."""
    import os

    address: str | None = link
    origin = "--link"
    if link is None:
        address, origin = os.environ.get(LINK_ENV) or None, LINK_ENV
    if (address is None and dry_run is None) or not isinstance(data, dict | None):
        return data, source
    section = (data or {}).get("link")
    if section is None:
        section = {}
    if not isinstance(section, dict):
        return data, source
    section = dict(section)
    notes = []
    if address is not None:
        section["address"] = address
        notes.append(f"link.address from {origin}")
    if dry_run is not None:
        section["dry_run"] = dry_run
        notes.append("link.dry_run from --dry-run")
    return {**(data or {}), "link": section}, f"{source} ({', '.join(notes)})"


def load_config(
    path: str | Path, *, link: str | None = None, dry_run: bool | None = None
) -> ServiceConfig:
    """Read and validate the YAML file at ``path``.

    ``link.address`` is overridden by ``link`` (``companion run --link URL``), else by the
    environment variable ``COMPANION_LINK`` (as MAVROS's ``fcu_url``), read here and nowhere else;
    ``dry_run`` (``--dry-run``) overrides ``link.dry_run``. Raises :class:`ConfigError` naming
    the file (and line for YAML syntax errors, the dotted key and the allowed values for
    validation errors; an override is named as such).
    """
    return parse_config(*_with_overrides(read_config_file(path), str(path), link, dry_run))

