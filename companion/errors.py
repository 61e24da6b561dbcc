"""The one exception tree of the product.

::

    CompanionError              anything the product raises on purpose
    ├── ConfigError             invalid configuration (names file, key, allowed values)
    ├── InputError              bad numeric input to a pure function (shape, NaN, negative)
    ├── CameraError             a camera source failed
    │   ├── CameraOpenError     it could not be opened
    │   ├── CameraStalledError  it stopped delivering frames
    │   └── EndOfStream         a finite source (file, replay) has no more frames
    ├── EvidenceError           an evidence stage failed on a frame
    ├── VehicleError            the autopilot link failed; carries the operation and result
    │   ├── VehicleTimeoutError   an operation missed its deadline
    │   ├── VehicleRejectedError  the autopilot refused (carries its result code)
    │   └── VehicleLinkLostError  no heartbeat from the autopilot
    ├── SafetyError             the safety envelope refused an action (e.g. a failed audit)
    ├── ControlSocketError      the CLI could not talk to the running service
    ├── RecorderError           the flight recorder failed
    │   └── LogReadError        a flight log could not be read
    ├── OptionalDependencyError a feature needs an optional extra that is not installed
    └── MissionError            a mission run could not be carried out

Errors carry what was being done and with which input in their message.
"""

from __future__ import annotations


class CompanionError(Exception):
    """Base class of every error the product raises on purpose."""


class ConfigError(CompanionError):
    """Invalid configuration: the message names the file, the key and what is allowed."""


class InputError(CompanionError, ValueError):
    """Invalid numeric input to a pure function (wrong shape, non-finite or negative values)."""


class CameraError(CompanionError):
    """A camera source failed."""


class CameraOpenError(CameraError):
    """A camera source could not be opened."""


class CameraStalledError(CameraError):
    """A camera source stopped delivering frames."""


class EndOfStream(CameraError):
    """A finite camera source (video file, log replay) has no more frames."""


class EvidenceError(CompanionError):
    """An evidence stage failed on a frame."""


class VehicleError(CompanionError):
    """The autopilot link failed.

    ``operation`` names what was being done ("arm", "offboard.start", ...); ``result`` carries the
    autopilot's or MAVSDK's result code when there is one.
    """

    def __init__(self, operation: str, message: str, result: object | None = None) -> None:
        super().__init__(f"{operation}: {message}" + (f" (result: {result})" if result else ""))
        self.operation = operation
        self.result = result


class VehicleTimeoutError(VehicleError):
    """A vehicle operation missed its deadline."""


class VehicleRejectedError(VehicleError):
    """The autopilot refused a command."""


class VehicleLinkLostError(VehicleError):
    """No heartbeat from the autopilot."""


class SafetyError(CompanionError):
    """The safety envelope refused an action."""


class ControlSocketError(CompanionError):
    """The CLI could not talk to the running service."""


class RecorderError(CompanionError):
    """The flight log could not be written or read (directory, file, format)."""


class LogReadError(RecorderError):
    """A flight log could not be read (missing, not MCAP, no such channel)."""


class OptionalDependencyError(CompanionError):
    """A feature needs an optional extra that is not installed; the message names the extra."""


class MissionError(CompanionError):
    """A mission run could not be carried out (the SITL did not start, a step failed)."""
