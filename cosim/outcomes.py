"""How a run ended: one outcome per model flown, the events the monitors found, and the exit code.

Every model a run flies (``reference``, ``pointmass``, ``jsbsim``) ends with one :class:`Outcome`:

``converged``
    the run reached its end and the formation error settled below the tolerance and stayed there for at
    least ``monitors.settle_dwell_s`` (10 s by default) to the end, or for the whole run;
``not_converged``
    the run reached its end, nothing unsafe happened, but the error did not settle;
``diverged``
    a monitor stopped the run or found it unbounded: formation error growing without bound, speed or
    altitude outside the envelope, stall, ground contact, the altitude floor, a non-finite state;
``interrupted``
    stopped by the user (Ctrl-C); the data up to then are kept;
``failed``
    an exception (a bug or a model failure) stopped it; the data up to then are kept.

What the monitors find along the way are :class:`Event` objects (time, agents, figures), kept in
``summary.json`` under ``events``. Their ``severity`` says what they mean for the verdict:

``safety``      loss of separation, stall, ground, altitude floor, non-finite state
``divergence``  the formation error or the speed grows without bound
``degraded``    sustained saturation or a limit cycle (oscillation) at the end of the run
``warning``     a pre-flight warning (e.g. the scenario's delay beyond the aircraft's margin)
``info``        faults of the network timeline, notes

Exit codes of ``cosim run`` (:func:`exit_code`), the most serious first:

===== ======================================================================================
130   interrupted by the user (Ctrl-C)
1     internal error (a bug in cosim or a crash of a model; the message names it)
6     a model failed mid-run (data kept)
5     a model diverged (formation error growing, stall, ground, altitude floor, speed or altitude limit)
4     a loss of separation or a degraded flight (saturation, oscillation)
3     a model did not converge
2     bad input (nothing ran)
0     every model flown converged and no safety, divergence or degraded event was found
===== ======================================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

OutcomeStatus = Literal["converged", "not_converged", "diverged", "interrupted", "failed"]
OUTCOME_STATUSES: tuple[str, ...] = ("converged", "not_converged", "diverged", "interrupted", "failed")

Severity = Literal["safety", "divergence", "degraded", "warning", "info"]
SEVERITIES: tuple[str, ...] = ("safety", "divergence", "degraded", "warning", "info")
#: Severities that make a run's verdict non-zero.
BLOCKING_SEVERITIES = frozenset({"safety", "divergence", "degraded"})

#: Exit codes (module docstring).
EXIT_OK = 0
EXIT_INTERNAL_ERROR = 1
EXIT_BAD_INPUT = 2
EXIT_NOT_CONVERGED = 3
EXIT_SAFETY = 4
EXIT_DIVERGED = 5
EXIT_FAILED = 6
EXIT_INTERRUPTED = 130


@dataclass(frozen=True)
class Event:
    """One finding of a monitor (or one fault of the network timeline).

    Attributes
    ----------
    kind : str
        What happened: ``separation``, ``divergence``, ``overspeed``, ``altitude``, ``stall``,
        ``ground``, ``altitude_floor``, ``non_finite``, ``saturation``, ``oscillation``, ``preflight``,
        or ``fault`` (then ``figures["fault"]`` names it: ``uav_loss``, ``link_down``, ...).
    model : str
        The model it happened in (``reference``, ``pointmass``, ``jsbsim``, or ``network`` for faults
        that every model sees).
    time_s : float
        Simulation time it started (s).
    severity : str
        One of :data:`SEVERITIES`.
    agents : tuple of int
        The agents involved, 0-based (messages number them from 1).
    message : str
        One line for people.
    end_time_s : float or None
        When it ended (s), for events that last (a loss of separation, a link outage).
    figures : dict
        The numbers behind it (e.g. ``min_distance_m``), JSON-ready.
    """

    kind: str
    model: str
    time_s: float
    severity: Severity
    agents: tuple[int, ...] = ()
    message: str = ""
    end_time_s: float | None = None
    figures: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.severity not in SEVERITIES:
            raise ValueError(f"Event.severity: got {self.severity!r}; allowed: {', '.join(SEVERITIES)}")
        object.__setattr__(self, "agents", tuple(int(a) for a in self.agents))

    @property
    def blocking(self) -> bool:
        """True when the event makes the run's verdict non-zero."""
        return self.severity in BLOCKING_SEVERITIES

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "model": self.model, "time_s": self.time_s, "end_time_s": self.end_time_s,
                "severity": self.severity, "agents": list(self.agents), "message": self.message,
                "figures": dict(self.figures)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Event:
        return cls(kind=data["kind"], model=data["model"], time_s=data["time_s"], severity=data["severity"],
                   agents=tuple(data.get("agents", ())), message=data.get("message", ""),
                   end_time_s=data.get("end_time_s"), figures=dict(data.get("figures", {})))


@dataclass(frozen=True)
class Outcome:
    """How one model's run ended.

    Attributes
    ----------
    status : str
        One of :data:`OUTCOME_STATUSES`.
    reason : str
        Why, in one line (e.g. ``"formation error 0.01 m < 1 m from 44.6 s"``).
    time_s : float or None
        When it was decided: the convergence time, the divergence time, the end of the run (s).
    agents : tuple of int
        The agents the reason names (0-based).
    advice : str
        What a user can try.
    """

    status: OutcomeStatus
    reason: str = ""
    time_s: float | None = None
    agents: tuple[int, ...] = ()
    advice: str = ""

    def __post_init__(self) -> None:
        if self.status not in OUTCOME_STATUSES:
            raise ValueError(f"Outcome.status: got {self.status!r}; allowed: {', '.join(OUTCOME_STATUSES)}")
        object.__setattr__(self, "agents", tuple(int(a) for a in self.agents))

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status, "reason": self.reason, "time_s": self.time_s, "agents": list(self.agents),
                "advice": self.advice}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Outcome:
        return cls(status=data["status"], reason=data.get("reason", ""), time_s=data.get("time_s"),
                   agents=tuple(data.get("agents", ())), advice=data.get("advice", ""))


_STATUS_CODE = {"interrupted": EXIT_INTERRUPTED, "failed": EXIT_FAILED, "diverged": EXIT_DIVERGED,
                "not_converged": EXIT_NOT_CONVERGED, "converged": EXIT_OK}
#: Precedence of exit codes, most serious first.
_PRECEDENCE = (EXIT_INTERRUPTED, EXIT_INTERNAL_ERROR, EXIT_FAILED, EXIT_DIVERGED, EXIT_SAFETY,
               EXIT_NOT_CONVERGED, EXIT_OK)


def exit_code(outcomes: dict[str, Outcome], events: list[Event] | tuple[Event, ...] = (),
              internal_error: bool = False) -> int:
    """The exit code of a run from each model's outcome and the events (table in the module docstring).

    Parameters
    ----------
    outcomes : dict
        Model name -> :class:`Outcome` of every model flown.
    events : sequence of Event
        The run's events; any blocking one (:data:`BLOCKING_SEVERITIES`) makes the code at least
        :data:`EXIT_SAFETY`.
    internal_error : bool
        A part of the run (the certificate) failed with an internal error: :data:`EXIT_INTERNAL_ERROR`.

    Returns
    -------
    int
        0 only when every outcome is ``converged`` and no event is blocking.
    """
    codes = {_STATUS_CODE[o.status] for o in outcomes.values()}
    if any(e.severity in ("safety", "degraded") for e in events):
        codes.add(EXIT_SAFETY)
    if any(e.severity == "divergence" for e in events):
        codes.add(EXIT_DIVERGED)
    if internal_error:
        codes.add(EXIT_INTERNAL_ERROR)
    codes.add(EXIT_OK)
    return next(c for c in _PRECEDENCE if c in codes)
