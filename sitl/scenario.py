"""Scenario files: the world, the vehicle's start, the camera and the fault schedule of one run.

A scenario is a YAML file in ``config/scenarios/`` (see ``docs/scenarios.md``). It is validated
once, at load time, into frozen objects; a bad file never starts a run: the error names the file,
the key path and what is allowed.

Conventions: world frame NED (north, east, down, metres) with the ground plane at ``down = 0``;
yaw in degrees clockwise from north; body frame FRD; colours are RGB 0-255 in the file (the
renderer writes BGR images).

A file may start from another with ``base: NAME`` (a scenario name or a path relative to the
file): the base is loaded first, nested mappings (``vehicle``, ``camera``, ``background``) are
merged key by key and every other top-level key (``targets``, ``faults``, ...) replaces the
base's. That is how the ``faults-*`` variants add a fault schedule to a plain scenario.
"""

from __future__ import annotations

import math
import types
import typing
from importlib.resources import files
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from yamlbounds import YamlLoadError, load_yaml_file, shorten

__all__ = [
    "CAMERA_FAULT_KINDS",
    "FAULT_KINDS",
    "VEHICLE_FAULT_KINDS",
    "BackgroundSpec",
    "CameraFreezeParams",
    "CameraLatencyParams",
    "CameraSpec",
    "CorruptFramesParams",
    "FaultSpec",
    "FrameDropParams",
    "Scenario",
    "ScenarioError",
    "TargetSpec",
    "TrajectorySpec",
    "VehicleSpec",
    "WaypointSpec",
    "camera_fault_params",
    "list_scenarios",
    "load_scenario",
    "scenario_dir",
]

CAMERA_FAULT_KINDS = ("camera_freeze", "frame_drop", "corrupt_frames", "camera_latency")
VEHICLE_FAULT_KINDS = ("link_loss", "mode_switch", "low_battery")
FAULT_KINDS = VEHICLE_FAULT_KINDS + CAMERA_FAULT_KINDS

FaultKind = Literal[
    "link_loss",
    "camera_freeze",
    "frame_drop",
    "corrupt_frames",
    "camera_latency",
    "mode_switch",
    "low_battery",
]

Vec3 = tuple[float, float, float]
Rgb = tuple[
    Annotated[int, Field(ge=0, le=255)],
    Annotated[int, Field(ge=0, le=255)],
    Annotated[int, Field(ge=0, le=255)],
]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class ScenarioError(ValueError):
    """A scenario file or value is invalid; the message names the file, the key and what is
    allowed."""


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


# ---------------------------------------------------------------------------------- vehicle


class VehicleSpec(_Frozen):
    """Where the vehicle starts and what disturbs it (the dynamics are the vehicle side's)."""

    start_ned_m: Vec3 = (0.0, 0.0, 0.0)
    start_yaw_deg: FiniteFloat = 0.0
    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    velocity_noise_m_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.02
    battery_capacity_s: PositiveFloat = 900.0
    # False: no GPS (indoor, position from vision / motion capture): the autopilot sends local
    # position only (no GPS_RAW_INT, GLOBAL_POSITION_INT, HOME_POSITION; no GPS bit in SYS_STATUS)
    gps: bool = True

    @field_validator("start_ned_m", "wind_ned_m_s")
    @classmethod
    def _finite(cls, v: Vec3) -> Vec3:
        if not all(math.isfinite(x) for x in v):
            raise ValueError("must be three finite numbers")
        return v


# ----------------------------------------------------------------------------------- camera


class CameraSpec(_Frozen):
    """The synthetic camera: a pinhole looking along body x (forward), tilted by the mount.

    ``mount_pitch_deg``: camera tilt relative to the body, nose-up positive (-90 looks straight
    down). ``stabilised``: a gimbal holds the camera level, so the vehicle's pitch and roll do
    not move the image (yaw still does).
    """

    width_px: Annotated[int, Field(ge=16, le=4096)] = 256
    height_px: Annotated[int, Field(ge=16, le=4096)] = 144
    hfov_deg: Annotated[float, Field(gt=10, lt=170)] = 90.0
    rate_hz: Annotated[float, Field(ge=10, le=30)] = 15.0
    mount_pitch_deg: Annotated[float, Field(ge=-90, le=90)] = 0.0
    jpeg_quality: Annotated[int, Field(ge=10, le=100)] = 90
    stabilised: bool = False


# ---------------------------------------------------------------------------------- targets


class WaypointSpec(_Frozen):
    """One point of a waypoint trajectory: the offset from the target's ``position_ned_m`` at
    scenario time ``t_s``, and optionally the velocity there (default: a shape-preserving
    estimate from the neighbours; zero at the first and last waypoint). Give equal velocities at
    the knots that several targets share to keep them in exact formation."""

    t_s: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    offset_ned_m: Vec3
    velocity_ned_m_s: Vec3 | None = None


class TrajectorySpec(_Frozen):
    """A smooth scripted motion, as an offset added to the target's ``position_ned_m``.

    ``kind: waypoints``: a shape-preserving (PCHIP-slope) cubic Hermite spline through
    ``waypoints``: continuous position and velocity, no overshoot between waypoints (equal
    consecutive offsets mean hovering), zero velocity at the first and last waypoint; the target
    holds its first offset before the first time and its last offset after the last time.
    ``kind: circle``: constant speed on a horizontal circle of
    ``radius_m`` around the offset ``center_offset_ned_m``, one lap per ``period_s``, starting at
    ``phase_deg`` (0 = north of the centre, clockwise seen from above).
    """

    kind: Literal["waypoints", "circle"]
    waypoints: tuple[WaypointSpec, ...] | None = None
    center_offset_ned_m: Vec3 = (0.0, 0.0, 0.0)
    radius_m: PositiveFloat | None = None
    period_s: PositiveFloat | None = None
    phase_deg: FiniteFloat = 0.0
    clockwise: bool = True

    @model_validator(mode="after")
    def _check_kind(self) -> TrajectorySpec:
        if self.kind == "waypoints":
            if self.waypoints is None or len(self.waypoints) < 2:
                raise ValueError("kind 'waypoints' needs 'waypoints' with at least 2 entries")
            times = [w.t_s for w in self.waypoints]
            if any(b <= a for a, b in zip(times, times[1:], strict=False)):
                raise ValueError(f"waypoint times must be strictly increasing (got {times})")
            if self.radius_m is not None or self.period_s is not None:
                raise ValueError("kind 'waypoints' takes no 'radius_m'/'period_s'")
        else:
            if self.radius_m is None or self.period_s is None:
                raise ValueError("kind 'circle' needs 'radius_m' and 'period_s'")
            if self.waypoints is not None:
                raise ValueError("kind 'circle' takes no 'waypoints'")
        return self


class TargetSpec(_Frozen):
    """A coloured target: a sphere (``radius_m``) or an axis-aligned box (``size_m``: extents
    along north, east, down). ``position_ned_m`` is its centre, or the origin of its
    ``trajectory``. ``reach_radius_m``: the vehicle has reached the target when its position is
    this close to the target centre (default: the target's radius plus 0.5 m).
    ``vanish_on_reach``: the target disappears from the world once the run reports it reached
    (``World.mark_reached``), for sequential navigation.
    """

    id: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
    shape: Literal["sphere", "box"] = "sphere"
    color_rgb: Rgb = (0, 200, 0)
    radius_m: PositiveFloat | None = None
    size_m: tuple[PositiveFloat, PositiveFloat, PositiveFloat] | None = None
    position_ned_m: Vec3
    trajectory: TrajectorySpec | None = None
    reach_radius_m: PositiveFloat | None = None
    vanish_on_reach: bool = False

    @model_validator(mode="after")
    def _check_shape(self) -> TargetSpec:
        if self.shape == "sphere":
            if self.radius_m is None or self.size_m is not None:
                raise ValueError("shape 'sphere' needs 'radius_m' (and no 'size_m')")
        elif self.size_m is None or self.radius_m is not None:
            raise ValueError("shape 'box' needs 'size_m' [north, east, down] (and no 'radius_m')")
        if self.reach_radius_m is None:
            object.__setattr__(self, "reach_radius_m", self.bounding_radius_m + 0.5)
        return self

    @property
    def bounding_radius_m(self) -> float:
        """Radius of the smallest sphere around the target's centre that holds it, in metres."""
        if self.radius_m is not None:
            return float(self.radius_m)
        if self.size_m is None:
            raise RuntimeError("bounding_radius_m: expected self.size_m is not None")
        return 0.5 * math.sqrt(sum(s * s for s in self.size_m))


# ----------------------------------------------------------------------------------- faults


class CameraFreezeParams(_Frozen):
    """``mode: stall``: no frames at all for the duration. ``mode: stuck``: the last image is
    sent again at the frame rate with its old capture time (and a new sequence number, unless
    ``repeat_seq``)."""

    mode: Literal["stall", "stuck"] = "stall"
    repeat_seq: bool = False


class FrameDropParams(_Frozen):
    """Frames are captured (they use a sequence number) but not delivered: each with
    ``probability``, and/or every ``every_nth`` frame."""

    probability: Annotated[float, Field(ge=0, le=1)] = 0.0
    every_nth: Annotated[int, Field(ge=2)] | None = None

    @model_validator(mode="after")
    def _some(self) -> FrameDropParams:
        if self.probability == 0.0 and self.every_nth is None:
            raise ValueError("give 'probability' (0 < p <= 1) and/or 'every_nth' (>= 2)")
        return self


CorruptMode = Literal["noise_rows", "shift_rows", "swap_channels", "truncate_jpeg"]


class CorruptFramesParams(_Frozen):
    """Damaged-cable garbage. Each affected frame (chosen with ``probability``) gets one of
    ``modes`` at random: ``noise_rows`` (a ``rows_fraction`` of rows, in bands, replaced by
    noise), ``shift_rows`` (bands of rows shifted sideways), ``swap_channels`` (colour channels
    permuted), ``truncate_jpeg`` (the JPEG bytes cut to ``truncate_keep_fraction``)."""

    probability: Annotated[float, Field(gt=0, le=1)] = 1.0
    modes: Annotated[tuple[CorruptMode, ...], Field(min_length=1)] = (
        "noise_rows",
        "shift_rows",
        "swap_channels",
    )
    rows_fraction: Annotated[float, Field(gt=0, le=1)] = 0.25
    truncate_keep_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.5


class CameraLatencyParams(_Frozen):
    """Every frame is delivered ``latency_s`` after its capture (with its true capture time)."""

    latency_s: Annotated[float, Field(gt=0, le=5)]


_CAMERA_PARAMS: dict[str, type[_Frozen]] = {
    "camera_freeze": CameraFreezeParams,
    "frame_drop": FrameDropParams,
    "corrupt_frames": CorruptFramesParams,
    "camera_latency": CameraLatencyParams,
}


class FaultSpec(_Frozen):
    """One scheduled fault: ``kind`` starts at scenario time ``at_s`` and lasts ``duration_s``.

    ``params`` depend on the kind. Camera faults' params are validated here (see the
    ``*Params`` models) and stored with their defaults filled in; the vehicle faults'
    (``link_loss``, ``mode_switch``, ``low_battery``) are a free mapping that the vehicle side
    validates.
    """

    kind: FaultKind
    at_s: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    duration_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _check_params(self) -> FaultSpec:
        model = _CAMERA_PARAMS.get(self.kind)
        if model is None:
            return self
        if self.duration_s <= 0:
            raise ValueError(f"a {self.kind} fault needs duration_s > 0")
        try:
            parsed = model.model_validate(self.params)
        except ValidationError as exc:
            raise ValueError(f"params of {self.kind}: {_describe_errors(exc, model)}") from None
        object.__setattr__(self, "params", parsed.model_dump())
        return self

    @property
    def end_s(self) -> float:
        return self.at_s + self.duration_s


def camera_fault_params(fault: FaultSpec) -> _Frozen:
    """The typed params of a camera fault (raises ScenarioError for a vehicle fault)."""
    model = _CAMERA_PARAMS.get(fault.kind)
    if model is None:
        raise ScenarioError(
            f"fault kind {fault.kind!r} is not a camera fault; allowed: {list(CAMERA_FAULT_KINDS)}"
        )
    return model.model_validate(fault.params)


# ------------------------------------------------------------------------------- background


class BackgroundSpec(_Frozen):
    """Ground and sky. The ground (``down = 0``) carries a procedural texture of
    ``ground_tile_m`` tiles in two colours with fine noise, so that optical flow has structure
    to track; it fades into ``horizon_rgb`` over ``fog_m``. The sky is a gradient from
    ``horizon_rgb`` to ``sky_rgb`` with procedural clouds (``sky_texture: clouds``) fixed to the
    world (they move with camera rotation, not translation). ``texture_seed`` defaults to the
    scenario seed."""

    ground_texture: Literal["tiles", "checker", "noise"] = "tiles"
    ground_tile_m: Annotated[float, Field(ge=0.1, le=20)] = 1.0
    ground_rgb: Rgb = (125, 110, 95)
    ground_alt_rgb: Rgb = (85, 78, 72)
    sky_texture: Literal["clouds", "plain"] = "clouds"
    sky_rgb: Rgb = (90, 140, 215)
    horizon_rgb: Rgb = (200, 210, 225)
    fog_m: Annotated[float, Field(gt=1)] = 80.0
    texture_seed: int | None = None


# --------------------------------------------------------------------------------- scenario


class Scenario(_Frozen):
    """One run's world and schedule. ``duration_s``: how long the run lasts (scenario time)."""

    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
    description: str = ""
    seed: Annotated[int, Field(ge=0)] = 0
    duration_s: PositiveFloat = 120.0
    autopilot: Literal["px4", "ardupilot"] = "px4"
    vehicle: VehicleSpec = VehicleSpec()
    camera: CameraSpec = CameraSpec()
    targets: tuple[TargetSpec, ...] = ()
    faults: tuple[FaultSpec, ...] = ()
    background: BackgroundSpec = BackgroundSpec()

    @model_validator(mode="after")
    def _check(self) -> Scenario:
        ids = [t.id for t in self.targets]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ValueError(f"target ids must be unique (repeated: {dupes})")
        for i, f in enumerate(self.faults):
            if f.at_s >= self.duration_s:
                raise ValueError(
                    f"faults[{i}] starts at {f.at_s} s, after the run ends ({self.duration_s} s)"
                )
        return self


# ---------------------------------------------------------------------------------- loading


def scenario_dir() -> Path:
    """The directory holding the shipped scenarios: ``scenarios/`` inside the ``sitl`` package
    (package data; in the repository a symlink to ``config/scenarios``)."""
    return Path(str(files("sitl").joinpath("scenarios")))


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios, sorted."""
    d = scenario_dir()
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario by name (``config/scenarios/<name>.yaml``) or by path.

    Raises ScenarioError naming the file, the key path and what is allowed.
    """
    path = _resolve(name_or_path, relative_to=None)
    raw = _load_raw(path, chain=())
    raw.setdefault("name", path.stem)
    try:
        return Scenario.model_validate(raw)
    except ValidationError as exc:
        raise ScenarioError(f"{path}: {_describe_errors(exc, Scenario)}") from None


def _resolve(name_or_path: str | Path, relative_to: Path | None) -> Path:
    text = str(name_or_path)
    looks_like_path = (
        isinstance(name_or_path, Path) or "/" in text or text.endswith((".yaml", ".yml"))
    )
    if looks_like_path:
        p = Path(text)
        if not p.is_absolute() and relative_to is not None:
            p = relative_to / p
        if not p.is_file():
            raise ScenarioError(f"{p}: no such scenario file")
        return p
    p = scenario_dir() / f"{text}.yaml"
    if not p.is_file():
        raise ScenarioError(
            f"unknown scenario {text!r}; allowed: {list_scenarios()} or a path to a .yaml file"
        )
    return p


def _load_raw(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    if path.resolve() in chain:
        raise ScenarioError(f"{path}: base: cycle through {[str(p) for p in chain]}")
    try:
        data = load_yaml_file(path)  # bounded: size, aliases, nesting, duplicate keys
    except YamlLoadError as exc:
        detail = str(exc).removeprefix(f"{path}: ")
        raise ScenarioError(f"{path}: not valid YAML: {detail}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError(
            f"{path}: top level must be a mapping of keys (got {type(data).__name__})"
        )
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ScenarioError(f"{path}: base: must be a scenario name or a path (got {base!r})")
    try:
        base_path = _resolve(base, relative_to=path.parent)
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: base: {exc}") from None
    merged = _load_raw(base_path, chain + (path.resolve(),))
    merged.pop("name", None)
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    return merged


# ----------------------------------------------------------------------- error description


def _describe_errors(exc: ValidationError, root: type[BaseModel]) -> str:
    parts = []
    errors = exc.errors(include_url=False)
    for err in errors[:20]:
        loc = err["loc"]
        key = _format_loc(loc) or "(top level)"
        etype = err["type"]
        if etype == "extra_forbidden":
            model = _model_at(root, loc[:-1])
            allowed = sorted(model.model_fields) if model else []
            parts.append(f"{key}: unknown key; allowed keys here: {allowed}")
        elif etype == "missing":
            parts.append(f"{key}: required key is missing")
        elif etype == "literal_error":
            parts.append(
                f"{key}: {_short(err.get('input'))} is not allowed; allowed: "
                f"{err['ctx']['expected']}"
            )
        else:
            msg = err["msg"].removeprefix("Value error, ")
            parts.append(f"{key}: {msg} (got {_short(err.get('input'))})")
    if len(errors) > 20:
        parts.append(f"and {len(errors) - 20} more problem(s) not shown")
    return shorten("; ".join(parts), 4000)


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _format_loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + part
    return out


def _model_at(root: type[BaseModel], loc: tuple[int | str, ...]) -> type[BaseModel] | None:
    model: type[BaseModel] | None = root
    for part in loc:
        if isinstance(part, int):
            continue
        if model is None or part not in model.model_fields:
            return None
        model = _find_model(model.model_fields[part].annotation)
    return model


def _find_model(annotation: object) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin is None and not isinstance(annotation, types.UnionType):
        return None
    for arg in typing.get_args(annotation):
        found = _find_model(arg)
        if found is not None:
            return found
    return None
