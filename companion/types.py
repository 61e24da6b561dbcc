"""The small typed values that flow along the pipeline (one direction):

camera -> ``Frame`` -> evidence stage -> evidence map (H x W float32 >= 0) -> controller ->
``ControllerOutput`` (holds a ``VelocityCommand``) -> safety envelope -> vehicle link.

Body frame is FRD (forward, right, down), as MAVSDK's ``VelocityBodyYawspeed``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera image.

    ``image_bgr``: H x W x 3 uint8, OpenCV channel order. ``t_capture_s``: capture time on the
    wall clock (``time.time()`` seconds); a source that cannot know it uses arrival time.
    ``seq``: strictly increasing per source; a gap means dropped frames.
    """

    seq: int
    t_capture_s: float
    image_bgr: np.ndarray


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """A body-frame (FRD) velocity and yaw-rate setpoint."""

    forward_m_s: float
    right_m_s: float
    down_m_s: float
    yawspeed_deg_s: float

    @classmethod
    def zero(cls) -> VelocityCommand:
        return cls(0.0, 0.0, 0.0, 0.0)

    def is_zero(self) -> bool:
        return not (self.forward_m_s or self.right_m_s or self.down_m_s or self.yawspeed_deg_s)


class DecisionPhase(enum.Enum):
    """What the neural population is doing."""

    NO_EVIDENCE = "no_evidence"  # nothing in view that counts as target evidence
    UNDECIDED = "undecided"  # activity spread over several options
    COMMITTED = "committed"  # a decision has been taken (tangent eigenvalue crossed zero)


@dataclass(frozen=True, slots=True)
class ControllerOutput:
    """What the neural controller returns for one evidence map.

    ``eigenvalue``: the dominant eigenvalue of the Jacobian restricted to the simplex's tangent
    space, per model time unit (the neurons' time constant is 1; not per second: one frame is
    ``dt * substeps`` model time). The decision detector compares ``Re(eigenvalue) / c``.
    ``direction_body``: unit FRD vector of the commanded
    direction, or None when there is none. ``target_share``: fraction of the view whose evidence is
    above background (the service uses it for target-reached / local avoidance).
    ``committed_now``: True only in the update where a commitment event happened;
    ``reversed_now``: True only in the update where a reversal (a change of mind after a
    commitment, :class:`companion.decision.Reversal`) happened.
    """

    command: VelocityCommand
    phase: DecisionPhase
    eigenvalue: complex
    direction_body: tuple[float, float, float] | None
    target_share: float
    committed_now: bool = False
    reversed_now: bool = False
