"""Online decision detection from the tangent eigenvalue trace and the population's options.

The math (see ``docs/fov-mechanism.md``): while the robot is undecided between options, the
neural state sits near the symmetric (undecided) equilibrium. The dominant eigenvalue
``lambda`` of the Jacobian restricted to the simplex's tangent space is the growth rate of the
decision mode there. ``lambda < 0``: the undecided state is stable. ``lambda`` crossing zero
upwards is the pitchfork (the undecided state has become unstable: *indecision*, the start of
the decision); the state then leaves it, and at the decided state ``lambda`` is negative again,
so the trace shows a spike. The detector turns that into events:

- :class:`Indecision` when ``Re(lambda) / rate_ref`` rises above ``+indecision_threshold``
  while several options are active (``indecision_threshold >= 0``; the exact crossing time is
  interpolated linearly between updates);
- :class:`Commitment` (kind ``"bifurcation"``) when, after an indecision, ``Re(lambda)/rate_ref``
  falls below ``-commitment_threshold`` (the end of the spike), or a single option has been the
  only one for ``single_option_s``. (A single option alone is not enough: while the eigenvalue
  is still positive the state is in transit, the losing option can dip below the threshold for
  a frame or two and come back, and then the robot goes the other way.)
- an evidence dropout (no options) shorter than ``memory_s`` does not cancel a pending
  indecision: the neural state carries the decision in progress;
- :class:`Commitment` (kind ``"vision"``) when the number of active options drops to one without
  a preceding indecision (a target left the view or was occluded, or an unfolded pitchfork:
  unequal targets, whose state follows the winner's branch with no eigenvalue crossing), or
  when evidence first shows a single option. The phase becomes COMMITTED without a crossing.
- With the options passed to :meth:`DecisionDetector.update` (the controller passes them), a
  commitment of either kind also needs the state to have actually chosen: the leading option
  holds ``commit_share`` of the above-background activity and leads the next by
  ``commit_margin``. The commitment names that option (index, bearing, share), the detector
  follows it frame to frame, and another option leading like that for ``reversal_s`` is a
  :class:`Reversal` (a change of mind; the phase stays COMMITTED, to the new option). A
  commitment to another option after the phase reopened is a :class:`Reversal` too.

``rate_ref`` makes the thresholds dimensionless; the controller passes ``a * k`` (= ``c``), the
scale of every rate in the model. Hysteresis: once committed, a new indecision needs the
eigenvalue to have gone below ``-commitment_threshold`` and then to rise above
``+indecision_threshold`` again, and the phase returns to UNDECIDED only after
``reopen_updates`` consecutive updates with two or more options none of which leads decisively.

The detector is O(1) per update and has no dependence on the dynamics module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from companion.errors import InputError
from companion.types import DecisionPhase

__all__ = [
    "Commitment",
    "DecisionConfig",
    "DecisionDetector",
    "DecisionEvent",
    "Indecision",
    "Option",
    "Reversal",
]


# (old key as parsed, how to name it, new name): YAML 1.1 parses an unquoted on/off as a boolean.
_RENAMED: tuple[tuple[object, str, str], ...] = (
    ("on", "'on'", "indecision_threshold"),
    ("off", "'off'", "commitment_threshold"),
    (True, "True (an unquoted on)", "indecision_threshold"),
    (False, "False (an unquoted off)", "commitment_threshold"),
)


class DecisionConfig(BaseModel):
    """Thresholds of the decision detector (dimensionless, eigenvalue / rate_ref)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data: Any) -> Any:
        """``on``/``off`` were renamed: YAML 1.1 reads an unquoted ``on``/``off`` as a boolean."""
        if isinstance(data, dict):
            for old, shown, new in _RENAMED:
                if any(key is old or (isinstance(old, str) and key == old) for key in data):
                    raise ValueError(
                        f"key {shown} was renamed to {new!r} (YAML 1.1 reads an unquoted on/off "
                        f"as a boolean); allowed keys: {', '.join(sorted(cls.model_fields))}"
                    )
        return data

    indecision_threshold: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Indecision when Re(lambda)/rate_ref rises above this (>= 0; 0 = the exact "
        "loss of stability of the undecided state). Range 0..1.",
    )
    reopen_updates: int = Field(
        3,
        ge=1,
        le=1000,
        description="After a commitment, the phase returns to UNDECIDED only when two or more "
        "options stay active for this many consecutive updates (against flicker). 1..1000.",
    )
    memory_s: float = Field(
        1.0,
        ge=0.0,
        le=60.0,
        description="A pending indecision survives evidence dropouts (no options) this long (s); "
        "the neural state keeps the decision in progress. 0..60.",
    )
    single_option_s: float = Field(
        0.2,
        ge=0.0,
        le=60.0,
        description="After an indecision, a single remaining option commits (before the "
        "eigenvalue is back below -commitment_threshold) once it has been the only option for "
        "this long (s): "
        "while the eigenvalue is positive the state is in transit and the other option can "
        "come back. 0 = commit on the first single-option update. 0..60.",
    )
    commitment_threshold: float = Field(
        0.002,
        ge=0.0,
        le=1.0,
        description="After an indecision, commitment when Re(lambda)/rate_ref falls below minus "
        "this "
        "(hysteresis against chatter at the crossing). Range 0..1.",
    )
    commit_share: float = Field(
        0.8,
        ge=0.0,
        le=1.0,
        description="With options passed to update(): commit (and reverse) only when the "
        "leading option holds at least this share of the above-background activity, i.e. the "
        "state has actually chosen. 0..1.",
    )
    commit_margin: float = Field(
        0.6,
        ge=0.0,
        le=1.0,
        description="... and leads the next option by at least this share. 0..1.",
    )
    reversal_s: float = Field(
        0.2,
        ge=0.0,
        le=60.0,
        description="After a commitment, another option that leads by commit_share and "
        "commit_margin for this long (s) is a change of mind: a Reversal event. 0..60.",
    )
    match_deg: float = Field(
        20.0,
        gt=0.0,
        le=180.0,
        description="After a commitment the chosen option is followed from frame to frame as "
        "the option whose bearing is nearest its last one, within this angle (deg). (0, 180].",
    )


@dataclass(frozen=True, slots=True)
class Indecision:
    """The undecided state lost stability (tangent eigenvalue crossed zero upwards)."""

    t_s: float
    eigenvalue: complex


@dataclass(frozen=True, slots=True)
class Option:
    """One option of the population: a cluster of above-background activity.

    ``azimuth_deg`` (positive right) and ``elevation_deg`` (positive up): body-frame bearing of
    the cluster's activity-weighted mean direction. ``share``: its part of all above-background
    activity, in [0, 1].
    """

    azimuth_deg: float
    elevation_deg: float
    share: float


@dataclass(frozen=True, slots=True)
class Commitment:
    """A decision was taken. ``direction_body``: unit FRD vector of the commanded direction.

    ``kind``: ``"bifurcation"`` (after an indecision) or ``"vision"`` (the options dropped to
    one without an indecision: the phase becomes COMMITTED without an eigenvalue crossing).
    ``t_onset_s``: time of the indecision that started it (None for vision decisions).
    ``azimuth_deg`` positive right, ``elevation_deg`` positive up (of ``direction_body``).
    The chosen option: ``option_index`` (its index among the ``n_options`` options, ordered
    left to right by azimuth; -1 when the caller passed no options), ``option_azimuth_deg`` /
    ``option_elevation_deg`` (its bearing, nan when unknown) and ``option_share`` (its share of
    the above-background activity).
    """

    t_s: float
    kind: Literal["bifurcation", "vision"]
    direction_body: tuple[float, float, float] | None
    azimuth_deg: float
    elevation_deg: float
    t_onset_s: float | None
    option_index: int = -1
    option_azimuth_deg: float = math.nan
    option_elevation_deg: float = math.nan
    option_share: float = math.nan
    n_options: int = 0


@dataclass(frozen=True, slots=True)
class Reversal:
    """A change of mind after a commitment: another option now holds the activity.

    ``from_azimuth_deg``: last bearing of the option chosen before; ``option_*`` and
    ``n_options`` describe the new choice as in :class:`Commitment`; ``direction_body`` /
    ``azimuth_deg`` are the commanded direction. The phase stays COMMITTED (to the new option).
    """

    t_s: float
    from_azimuth_deg: float
    direction_body: tuple[float, float, float] | None
    azimuth_deg: float
    elevation_deg: float
    option_index: int
    option_azimuth_deg: float
    option_elevation_deg: float
    option_share: float
    n_options: int


DecisionEvent = Indecision | Commitment | Reversal


def _angles(d: tuple[float, float, float] | None) -> tuple[float, float]:
    if d is None:
        return math.nan, math.nan
    x, y, z = d
    return math.degrees(math.atan2(y, x)), math.degrees(math.atan2(-z, math.hypot(x, y)))


class DecisionDetector:
    """Stateful, online: call :meth:`update` once per controller update (camera rate)."""

    def __init__(self, config: DecisionConfig | None = None) -> None:
        self.config = config or DecisionConfig()
        self.reset()

    def reset(self) -> None:
        self._phase = DecisionPhase.NO_EVIDENCE
        self._t_prev: float | None = None
        self._x_prev = math.nan
        self._onset: float | None = None  # time of the pending indecision
        self._armed = True  # a new indecision needs the eigenvalue below -off since the last one
        self._multi_count = 0  # consecutive updates with >= 2 options
        self._t_single: float | None = None  # since when exactly 1 option has been active
        self._t_last_evidence: float | None = None
        self._chosen: Option | None = None  # the committed option, followed frame to frame
        self._t_rival: float | None = None  # since when another option has led decisively
        self._options: tuple[Option, ...] | None = None

    @property
    def chosen(self) -> Option | None:
        """The option committed to (its latest bearing), or None (no commitment, or the caller
        passes no options)."""
        return self._chosen

    @property
    def phase(self) -> DecisionPhase:
        return self._phase

    @property
    def indecisive(self) -> bool:
        """True between an indecision event and the commitment that ends it."""
        return self._onset is not None

    def update(
        self,
        t_s: float,
        eigenvalue: complex,
        n_options: int,
        direction_body: tuple[float, float, float] | None,
        rate_ref: float = 1.0,
        options: tuple[Option, ...] | None = None,
    ) -> list[DecisionEvent]:
        """Advance with one sample; return the events it produced (usually none).

        ``t_s``: sample time (s, non-decreasing). ``eigenvalue``: dominant tangent eigenvalue
        (per model time unit; the thresholds compare ``Re(eigenvalue) / rate_ref``).
        ``n_options``: active options (clusters of above-background activity; 0 = no
        evidence). ``direction_body``: the commanded unit direction or None. ``rate_ref`` > 0
        scales the eigenvalue (the controller passes ``a * k = c``). ``options``: the options
        themselves, ordered left to right (the controller passes them); with them a
        commitment also needs the leading option to hold ``commit_share`` of the activity and
        lead the next by ``commit_margin``, the commitment names that option, and a later
        decisive lead of another option is a :class:`Reversal`. Returns the events of this
        sample: at most one :class:`Indecision`, :class:`Commitment` or :class:`Reversal`.
        """
        t = float(t_s)
        if not math.isfinite(t) or (self._t_prev is not None and t < self._t_prev):
            raise InputError(f"t_s must be finite and non-decreasing, got {t_s!r}")
        if not (rate_ref > 0.0 and math.isfinite(rate_ref)):
            raise InputError(f"rate_ref must be positive, got {rate_ref!r}")
        if n_options < 0:
            raise InputError(f"n_options must be >= 0, got {n_options!r}")
        self._options = options
        x = complex(eigenvalue).real / rate_ref
        if not math.isfinite(x):
            x = self._x_prev if math.isfinite(self._x_prev) else -1.0
        events: list[DecisionEvent] = []
        on, off = self.config.indecision_threshold, self.config.commitment_threshold
        # options decisively led by one (the chosen one after a commitment) do not reopen
        undecided = n_options >= 2 and (options is None or self._leader() is None)
        self._multi_count = self._multi_count + 1 if undecided else 0
        reopen = self._multi_count >= self.config.reopen_updates
        if n_options != 1:
            self._t_single = None
        elif self._t_single is None:
            self._t_single = t
        single_settled = (
            self._t_single is not None and t - self._t_single >= self.config.single_option_s
        )

        if n_options > 0:
            self._t_last_evidence = t
        if self._chosen is not None and options:
            committed = self._phase == DecisionPhase.COMMITTED and self._onset is None
            rev = self._follow(t, options, direction_body, committed)
            if rev is not None:
                if x < -off:
                    self._armed = True
                self._t_prev, self._x_prev = t, x
                return [rev]
        if n_options == 0:
            self._phase = DecisionPhase.NO_EVIDENCE
            stale = (
                self._t_last_evidence is None or t - self._t_last_evidence > self.config.memory_s
            )
            if stale:
                self._onset = None
                self._chosen = None  # nothing in view for memory_s: the next choice is new
        elif (
            self._onset is None
            and self._armed
            and n_options >= 2
            and x > on
            and (self._phase != DecisionPhase.COMMITTED or reopen)
        ):
            # the undecided state lost stability: interpolate the crossing of `on`
            t_on = t
            if self._t_prev is not None and math.isfinite(self._x_prev) and self._x_prev <= on:
                frac = (on - self._x_prev) / (x - self._x_prev)
                t_on = self._t_prev + frac * (t - self._t_prev)
            self._onset = t_on
            self._armed = False
            self._phase = DecisionPhase.UNDECIDED
            events.append(Indecision(t_s=t_on, eigenvalue=complex(eigenvalue)))
        elif self._onset is not None and (x < -off or single_settled) and self._chose():
            events.append(self._commit(t, "bifurcation", direction_body))
        elif self._onset is not None:
            self._phase = DecisionPhase.UNDECIDED  # evidence back after a dropout, still deciding
        elif (
            self._onset is None
            and n_options == 1
            and self._phase != DecisionPhase.COMMITTED
            and self._chose()
        ):
            events.append(self._commit(t, "vision", direction_body))
        elif self._onset is None and n_options >= 2 and self._phase == DecisionPhase.NO_EVIDENCE:
            self._phase = DecisionPhase.UNDECIDED
        elif self._onset is None and reopen and self._phase == DecisionPhase.COMMITTED:
            # a new option became active alongside the chosen one: undecided again
            self._phase = DecisionPhase.UNDECIDED
        if x < -off:
            self._armed = True
        self._t_prev, self._x_prev = t, x
        return events

    def _leader(self) -> tuple[int, Option] | None:
        """The leading option if it leads decisively (share and margin), else None."""
        opts = self._options
        if not opts:
            return None
        i = max(range(len(opts)), key=lambda j: opts[j].share)
        second = max((o.share for j, o in enumerate(opts) if j != i), default=0.0)
        lead = opts[i]
        cfg = self.config
        if lead.share >= cfg.commit_share and lead.share - second >= cfg.commit_margin:
            return i, lead
        return None

    def _chose(self) -> bool:
        """Has the state chosen? (Always True without options: the eigenvalue rule alone.)"""
        return self._options is None or self._leader() is not None

    def _follow(
        self,
        t: float,
        options: tuple[Option, ...],
        d: tuple[float, float, float] | None,
        committed: bool,
    ) -> Reversal | None:
        """Follow the chosen option; while committed, a decisive lead of another one for
        ``reversal_s`` is a reversal."""
        if self._chosen is None:
            raise RuntimeError("_follow called with no chosen option")
        prev = self._chosen
        near = min(options, key=lambda o: abs(o.azimuth_deg - prev.azimuth_deg))
        if abs(near.azimuth_deg - prev.azimuth_deg) <= self.config.match_deg:
            self._chosen = near
        leader = self._leader()
        if not committed:
            self._t_rival = None
            return None
        if leader is None or leader[1] is self._chosen:
            self._t_rival = None
            return None
        if self._t_rival is None:
            self._t_rival = t
        if t - self._t_rival < self.config.reversal_s:
            return None
        i, lead = leader
        az, el = _angles(d)
        self._chosen, self._t_rival = lead, None
        return Reversal(
            t,
            prev.azimuth_deg,
            d,
            az,
            el,
            i,
            lead.azimuth_deg,
            lead.elevation_deg,
            lead.share,
            len(options),
        )

    def _commit(
        self, t: float, kind: Literal["bifurcation", "vision"], d: tuple[float, float, float] | None
    ) -> Commitment | Reversal:
        """Commit; a new commitment to another option than the one chosen before (after the
        phase reopened) is reported as the change of mind it is: a :class:`Reversal`."""
        az, el = _angles(d)
        onset = self._onset if kind == "bifurcation" else None
        leader = self._leader()
        prev = self._chosen
        if (
            leader is not None
            and prev is not None
            and abs(leader[1].azimuth_deg - prev.azimuth_deg) > self.config.match_deg
        ):
            i, lead = leader
            self._chosen, self._t_rival, self._onset = lead, None, None
            self._phase = DecisionPhase.COMMITTED
            self._multi_count = 0
            return Reversal(
                t,
                prev.azimuth_deg,
                d,
                az,
                el,
                i,
                lead.azimuth_deg,
                lead.elevation_deg,
                lead.share,
                len(self._options or ()),
            )
        if leader is None:
            ev = Commitment(t, kind, d, az, el, onset)
            self._chosen = None
        else:
            i, lead = leader
            n_opt = len(self._options or ())
            ev = Commitment(
                t,
                kind,
                d,
                az,
                el,
                onset,
                i,
                lead.azimuth_deg,
                lead.elevation_deg,
                lead.share,
                n_opt,
            )
            self._chosen = lead
        self._t_rival = None
        self._onset = None
        self._phase = DecisionPhase.COMMITTED
        self._multi_count = 0
        return ev
