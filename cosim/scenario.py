"""The scenario: one validated description of an experiment, read from TOML.

Sections (all keys checked; unknown keys are rejected)::

    name, description, seed, duration_s, model
    [agents]     count, offsets_m | formation + spacing_m, aircraft
    [topology]   kind, n-free parameters (probability, seed, edges, weights)
    [control]    alpha, gamma, law, control_rate_hz
    [reference]  position_m, velocity_mps, acceleration_mps2      (q0(0), p0, u0; NED, metres)
    [delay]      kind, max_delay_s (d), max_rate (rho), ...
    [initial]    kind = "explicit" | "box" | "flyable", history = "moving" | "constant", ...
    [network]    semantics, broadcast_rate_hz, loss_probability, stale_timeout_s, max_consecutive_losses
    [[faults]]   kind = "uav_loss" | "link_down" | "burst_loss" | "jitter" | "topology_switch", time_s, ...
    [environment] wind_ned_mps, [environment.shear], turbulence, turbulence_model, windspeed_at_20ft_mps,
                 [[environment.gusts]] (time_s, duration_s | length_m, amplitude_ned_mps, agents)
    [sensors]    [sensors.gnss] (rate_hz, noise, bias, latency_s), [sensors.airspeed|attitude|rates|...]
    [flight]     fdm_rate_hz, origin, limits, safety distance
    [integration] dt_s
    [certificate] budget_s, criteria, max_delay
    [monitors]    tolerance_m, on_separation, divergence_*, max_speed_mps, max_altitude_m, ...

Positions are in one local NED frame (x north, y east, z down, metres) whose origin is
``flight.origin_*`` at sea level; altitude h is ``-z``.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from cosim import limits as lim
from cosim.errors import InputError
from cosim.network import topology as topo

Pos = Annotated[float, Field(gt=0)]
# Bounded quantities (cosim.limits): far beyond any formation, well inside what the arithmetic survives.
Gain = Annotated[float, Field(ge=lim.GAIN_MIN, le=lim.GAIN_MAX)]
Hz = Annotated[float, Field(gt=0, le=lim.RATE_MAX_HZ)]
Seconds = Annotated[float, Field(ge=0, le=lim.TIME_MAX_S)]
Duration = Annotated[float, Field(gt=0, le=lim.TIME_MAX_S)]
DelayS = Annotated[float, Field(ge=0, le=lim.DELAY_MAX_S)]
Distance = Annotated[float, Field(gt=0, le=lim.POSITION_MAX_M)]
Coordinate = Annotated[float, Field(ge=-lim.POSITION_MAX_M, le=lim.POSITION_MAX_M)]
Velocity = Annotated[float, Field(ge=-lim.SPEED_MAX_MPS, le=lim.SPEED_MAX_MPS)]
Speed = Annotated[float, Field(gt=0, le=lim.SPEED_MAX_MPS)]
Acceleration = Annotated[float, Field(ge=-lim.ACCELERATION_MAX_MPS2, le=lim.ACCELERATION_MAX_MPS2)]
PositionVec = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
VelocityVec = Annotated[list[Velocity], Field(min_length=3, max_length=3)]
AccelerationVec = Annotated[list[Acceleration], Field(min_length=3, max_length=3)]
#: A tuple field of a strict section that also takes a list (TOML's arrays); its items stay strict.
LAX_TUPLE = Field(strict=False)
#: A link ``[i, j]`` between 0-based agents. With ``directed = false`` (the default) it names both
#: directions i -> j and j -> i; with ``directed = true`` only sender i -> receiver j.
Link = Annotated[tuple[int, int], LAX_TUPLE]
#: A course (deg) about the reference's: one turn either way at most.
CourseDeg = Annotated[float, Field(ge=-360, le=360)]


class _Section(BaseModel):
    # No inf or nan anywhere (TOML has both literals): a duration of inf or a gain of nan is never meant. Strict:
    # a value of the wrong type is refused, not converted (the text "1.5" or true for a number, 3.0 for a count;
    # an integer is still a float); tuple fields (``LAX_TUPLE``) also take TOML's arrays.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True)


class AgentsConfig(_Section):
    count: int = Field(ge=1, le=1000)
    #: Formation offsets c_i, one ``[north, east, down]`` per agent (metres). Generated (and
    #: replaced) when ``formation`` is set.
    offsets_m: list[PositionVec]
    #: A model folder under ``aircraft/``.
    aircraft: str = "aerosonde"
    #: Generate ``offsets_m`` for ``count`` agents (see :func:`formation_offsets`); lets a sweep change
    #: ``agents.count`` with consistent offsets. ``None``: use ``offsets_m`` as given.
    formation: Literal["line", "grid", "vee"] | None = None
    #: Spacing of the generated formation (m).
    spacing_m: Distance = 50.0

    @model_validator(mode="before")
    @classmethod
    def _generate_offsets(cls, data: Any) -> Any:
        # type(...) is int: a boolean count is refused by the field, not generated for
        if isinstance(data, dict) and data.get("formation") is not None and type(data.get("count")) is int:
            spacing = data.get("spacing_m", 50.0)
            if isinstance(spacing, int | float) and spacing > 0 and 1 <= data["count"] <= 1000:
                data = {**data, "offsets_m": formation_offsets(data["formation"], data["count"], spacing).tolist()}
        return data

    @model_validator(mode="after")
    def _offsets_match_count(self) -> AgentsConfig:
        if len(self.offsets_m) != self.count:
            raise ValueError(
                f"agents.offsets_m: got {len(self.offsets_m)} offsets; needs exactly agents.count = {self.count}"
            )
        return self


def formation_offsets(kind: str, n: int, spacing_m: float) -> np.ndarray:
    """Formation offsets c_i, shape ``(n, 3)`` (m, NED, level), ``spacing_m`` between neighbours.

    * ``line``: abreast along east, centred: ``east_i = (i - (n - 1) / 2) s``.
    * ``grid``: ``ceil(sqrt(n))`` abreast per row, rows stacked behind (towards south), centred.
    * ``vee``: the last agent at the apex ``[s, 0, 0]``; the others in pairs behind it, pair k
      (k = 1, 2, ...) at ``[s - k s, +-k s, 0]`` (first of the pair to the east). For n = 3,
      s = 50 m this gives the paper's offsets c1 = [0, 50, 0], c2 = [0, -50, 0], c3 = [50, 0, 0].
    """
    if kind not in ("line", "grid", "vee"):
        raise InputError("agents.formation", kind, "one of 'line', 'grid', 'vee'")
    if n < 1:
        raise InputError("agents.count", n, "at least 1 agent")
    c = np.zeros((n, 3))
    if kind == "line":
        c[:, 1] = (np.arange(n) - (n - 1) / 2) * spacing_m
    elif kind == "grid":
        cols = int(np.ceil(np.sqrt(n)))
        rows = int(np.ceil(n / cols))
        idx = np.arange(n)
        c[:, 0] = -(idx // cols - (rows - 1) / 2) * spacing_m
        c[:, 1] = (idx % cols - (cols - 1) / 2) * spacing_m
    else:
        c[n - 1] = [spacing_m, 0.0, 0.0]
        for i in range(n - 1):
            k = i // 2 + 1
            c[i] = [spacing_m - k * spacing_m, (1 if i % 2 == 0 else -1) * k * spacing_m, 0.0]
    return c


def closest_pair(points: np.ndarray) -> tuple[int, int, float]:
    """The two closest of ``(n, 3)`` points (n >= 2): their indices and distance (m)."""
    dist = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    dist[np.diag_indices(len(points))] = np.inf
    i, j = np.unravel_index(np.argmin(dist), dist.shape)
    return int(i), int(j), float(dist[i, j])


class TopologyConfig(_Section):
    kind: Literal["paper", "complete", "path", "star", "ring", "random", "edges", "adjacency"] = "paper"
    probability: float | None = Field(default=None, ge=0, le=1)
    seed: int | None = Field(default=None, ge=0)
    edges: list[Link] | None = None
    weights: list[Gain] | None = None
    #: kind = "adjacency": the full weighted matrix (symmetric, nonnegative, zero diagonal).
    adjacency: list[list[Annotated[float, Field(ge=0, le=lim.GAIN_MAX)]]] | None = None
    #: Scale every edge weight (the paper uses 1).
    weight: Gain = 1.0

    def build(self, n: int) -> topo.Topology:
        """The graph on ``n`` agents."""
        if self.kind == "paper":
            if n != 3:
                raise InputError("topology.kind", "paper", f"the paper's graph has 3 agents, agents.count is {n}")
            t = topo.paper()
        elif self.kind == "random":
            if self.probability is None or self.seed is None:
                raise InputError("topology", self.kind, "random needs topology.probability and topology.seed")
            t = topo.random_connected(n, self.probability, self.seed)
        elif self.kind == "adjacency":
            rows = self.adjacency if self.adjacency is not None else []
            if len(rows) != n or any(len(row) != n for row in rows):
                raise InputError("topology.adjacency", [len(row) for row in rows],
                                 f"kind = 'adjacency' needs an {n} x {n} matrix: {n} rows of {n} weights (row lengths "
                                 "are shown)")
            a = np.asarray(rows, dtype=float)
            if a.shape != (n, n):
                raise InputError("topology.adjacency", self.adjacency, f"kind = 'adjacency' needs an {n} x {n} matrix")
            t = topo.Topology(a, "adjacency")
        elif self.kind == "edges":
            if not self.edges:
                raise InputError("topology.edges", self.edges, "kind = 'edges' needs a list of [i, j] pairs")
            t = topo.from_edges(n, list(self.edges), self.weights)
        else:
            build = {"complete": topo.complete, "path": topo.path, "star": topo.star, "ring": topo.ring}[self.kind]
            try:
                t = build(n)
            except InputError as exc:  # the graph's own size field is agents.count in a scenario
                if not exc.field.endswith(".n"):
                    raise
                raise InputError("agents.count", n, f"topology.kind = '{self.kind}': {exc.allowed}") from None
        if self.weight != 1.0:
            t = topo.Topology(t.adjacency * self.weight, t.name)
        return t


class ControlConfig(_Section):
    alpha: Gain = 1.0
    gamma: Gain = 1.0
    #: ``compensated``: receivers add q0(t) - q0(t_send) (THEORY.md 2.1, the default);
    #: ``literal``: the paper's law as printed (steady along-track error with a moving reference);
    #: ``velocity_predict``: q_j + tau p_j, the tempting fix that changes the loop (for study only).
    law: Literal["compensated", "literal", "velocity_predict"] = "compensated"
    #: How often the formation law is evaluated in the JSBSim run (Hz).
    control_rate_hz: Hz = 20.0


class ReferenceConfig(_Section):
    """Formation centre: q0(t) = q0(0) + p0 t + u0 t^2 / 2 (NED)."""

    position_m: PositionVec = [0.0, 0.0, -300.0]
    velocity_mps: VelocityVec = [20.0, 0.0, 0.0]
    acceleration_mps2: AccelerationVec = [0.0, 0.0, 0.0]


class DelayConfig(_Section):
    """Delay process tau(t) with 0 <= tau <= d and tau' <= rho (see :mod:`cosim.network.delay`)."""

    kind: Literal["none", "constant", "sinusoidal", "random"] = "constant"
    #: d, the delay bound (s).
    max_delay_s: Annotated[float, Field(gt=0, le=lim.DELAY_MAX_S)] = 0.7
    #: rho, the bound on the delay rate (dimensionless, < 1).
    max_rate: float = Field(default=0.5, ge=0)
    #: constant: the delay (defaults to d).
    value_s: DelayS | None = None
    #: one independent realisation per directed link (else one tau(t) shared by all links).
    per_link: bool = False
    #: random: correlation time of the bounded random process (s).
    correlation_time_s: Duration = 2.0

    @model_validator(mode="after")
    def _check(self) -> DelayConfig:
        if self.max_rate >= 1:
            raise ValueError(f"delay.max_rate: got {self.max_rate}; rho must be in [0, 1)")
        if self.value_s is not None and self.value_s > self.max_delay_s:
            raise ValueError(
                f"delay.value_s: got {self.value_s}; must not exceed delay.max_delay_s = {self.max_delay_s}"
            )
        return self

    @property
    def constant_value_s(self) -> float:
        return self.max_delay_s if self.value_s is None else self.value_s


class InitialConfig(_Section):
    """Initial states, relative to the formation slot q0(0) + c_i unless ``relative_to = "origin"``.

    ``explicit``: ``positions_m`` and ``velocities_mps`` (one row per agent).
    ``box``: positions and velocities uniform in boxes (the paper: [0, 200] m, [0, 10] m/s).
    ``flyable``: positions in the box; speed uniform in ``speed_range_mps``, course uniform in
    ``course_range_deg`` about the reference course, level flight (THEORY.md 2.6).
    """

    kind: Literal["explicit", "box", "flyable"] = "flyable"
    relative_to: Literal["slot", "origin"] = "slot"
    positions_m: list[PositionVec] | None = None
    velocities_mps: list[VelocityVec] | None = None
    position_min_m: PositionVec = [0.0, 0.0, 0.0]
    position_max_m: PositionVec = [200.0, 200.0, 0.0]
    velocity_min_mps: VelocityVec = [0.0, 0.0, 0.0]
    velocity_max_mps: VelocityVec = [10.0, 10.0, 0.0]
    speed_range_mps: Annotated[tuple[Velocity, Velocity], LAX_TUPLE] = (18.0, 24.0)
    course_range_deg: Annotated[tuple[CourseDeg, CourseDeg], LAX_TUPLE] = (-20.0, 20.0)
    #: The state before t = 0, seen through the delays in both runs: ``moving``: straight unaccelerated
    #: flight, q(s) = q(0) + p(0) s, p(s) = p(0) (aircraft already flying; a formation started in its slots
    #: at p0 stays there); ``constant``: q(s) = q(0), p(s) = p(0) (the paper's DDE convention; with the
    #: compensated law every neighbour then looks |p0| tau(0) ahead until t > tau(0)).
    history: Literal["moving", "constant"] = "moving"

    @model_validator(mode="after")
    def _check(self) -> InitialConfig:
        if self.kind == "explicit" and (self.positions_m is None or self.velocities_mps is None):
            raise ValueError("initial: kind = 'explicit' needs initial.positions_m and initial.velocities_mps")
        for name in ("position", "velocity"):
            lo, hi = getattr(self, f"{name}_min_{'m' if name == 'position' else 'mps'}"), getattr(
                self, f"{name}_max_{'m' if name == 'position' else 'mps'}"
            )
            if any(a > b for a, b in zip(lo, hi, strict=True)):
                raise ValueError(f"initial.{name}_min: got {lo} > max {hi}; each min must be <= its max")
        for key in ("speed_range_mps", "course_range_deg"):
            lo, hi = getattr(self, key)
            if lo > hi:
                raise ValueError(f"initial.{key}: got [{lo}, {hi}]; needs min <= max")
        if self.speed_range_mps[0] <= 0:
            raise ValueError(f"initial.speed_range_mps: got {self.speed_range_mps}; speeds must be > 0")
        return self


class NetworkConfig(_Section):
    #: ``ideal``: neighbour state at exactly t - tau(t) (the DDE); ``packet``: discrete messages.
    semantics: Literal["ideal", "packet"] = "ideal"
    broadcast_rate_hz: Hz = 20.0
    loss_probability: float = Field(default=0.0, ge=0, lt=1)
    #: A receiver drops a neighbour from its law while the newest message it holds from it is older than
    #: this (s), and takes it back when a fresher one arrives: how a lost UAV or a link outage re-forms
    #: on the remaining graph. ``None``: d + the largest jitter + (k + 1) / broadcast_rate_hz with
    #: k = max(max_consecutive_losses, 4) (:func:`cosim.network.faults.stale_timeout_s`).
    stale_timeout_s: Duration | None = None
    #: The most consecutive messages a link may lose at random: the certificates' effective delay bound
    #: assumes it (:func:`cosim.network.faults.effective_delay_bound_s`), and the channel enforces it (after k
    #: losses in a row the next message is delivered); ``None``: no cap, no such assumption.
    max_consecutive_losses: int | None = Field(default=None, ge=0)

    @model_validator(mode="after")
    def _losses_consistent(self) -> NetworkConfig:
        if self.max_consecutive_losses == 0 and self.loss_probability > 0:
            raise ValueError(f"network.max_consecutive_losses: got 0 with loss_probability = {self.loss_probability}"
                             "; 0 means no message is ever lost: set loss_probability = 0, or allow k >= 1 losses")
        return self


# ----- the network's fault timeline (cosim.network.faults) -----------------------------------------
#: Sensor noise and bias standard deviations (units per sensor; at most a million of them).
SensorStd = Annotated[float, Field(ge=0, le=1e6)]


class _Fault(_Section):
    #: When the fault starts (s of simulation time).
    time_s: Seconds


class UavLossFault(_Fault):
    """UAV ``agent`` is lost at ``time_s``: it sends nothing from then on, and hears nothing."""

    kind: Literal["uav_loss"]
    agent: int = Field(ge=0)


class LinkDownFault(_Fault):
    """No message crosses ``link`` during [time_s, end_s): one in transit at any moment of it is lost."""

    kind: Literal["link_down"]
    end_s: Seconds
    link: Link
    directed: bool = False


class BurstLossFault(_Fault):
    """Gilbert-Elliott burst loss on top of ``network.loss_probability`` (one chain per directed link).

    The chain moves once per message between a good and a bad state; a message is lost with probability
    ``loss_in_bad`` in the bad state and ``loss_in_good`` in the good one. Give ``mean_burst_length``
    (mean stay in the bad state, messages: P(bad -> good) = 1 / mean_burst_length) and either
    ``loss_rate`` (the chain's stationary loss rate) or ``p_good_to_bad``.
    """

    kind: Literal["burst_loss"]
    #: ``None``: to the end of the run.
    end_s: Seconds | None = None
    mean_burst_length: float = Field(ge=1)
    loss_rate: float | None = Field(default=None, gt=0, lt=1)
    p_good_to_bad: float | None = Field(default=None, gt=0, le=1)
    loss_in_bad: float = Field(default=1.0, gt=0, le=1)
    loss_in_good: float = Field(default=0.0, ge=0, lt=1)
    #: Restrict the fault to these links (``None``: every link).
    links: list[Link] | None = None
    directed: bool = False

    @property
    def p_bad_to_good(self) -> float:
        return 1.0 / self.mean_burst_length

    @property
    def bad_fraction(self) -> float:
        """Stationary probability of the bad state."""
        if self.p_good_to_bad is not None:
            return self.p_good_to_bad / (self.p_good_to_bad + self.p_bad_to_good)
        return (self.loss_rate - self.loss_in_good) / (self.loss_in_bad - self.loss_in_good)

    @property
    def good_to_bad(self) -> float:
        """P(good -> bad) per message."""
        if self.p_good_to_bad is not None:
            return self.p_good_to_bad
        pb = self.bad_fraction
        return self.p_bad_to_good * pb / (1.0 - pb)

    @property
    def stationary_loss_rate(self) -> float:
        pb = self.bad_fraction
        return pb * self.loss_in_bad + (1.0 - pb) * self.loss_in_good

    @model_validator(mode="after")
    def _check(self) -> BurstLossFault:
        if (self.loss_rate is None) == (self.p_good_to_bad is None):
            raise ValueError("burst_loss: give exactly one of loss_rate and p_good_to_bad")
        if self.loss_in_good >= self.loss_in_bad:
            raise ValueError(f"burst_loss.loss_in_good: got {self.loss_in_good}; must be below loss_in_bad "
                             f"= {self.loss_in_bad}")
        if self.loss_rate is not None:
            if not self.loss_in_good < self.loss_rate < self.loss_in_bad:
                raise ValueError(f"burst_loss.loss_rate: got {self.loss_rate}; must lie strictly between "
                                 f"loss_in_good = {self.loss_in_good} and loss_in_bad = {self.loss_in_bad}")
            if self.good_to_bad > 1:
                top = self.loss_in_good + (self.loss_in_bad - self.loss_in_good) / (1 + self.p_bad_to_good)
                raise ValueError(f"burst_loss.loss_rate: got {self.loss_rate}; with mean_burst_length = "
                                 f"{self.mean_burst_length} it needs P(good -> bad) > 1: at most {top:.6g}")
        return self


class JitterFault(_Fault):
    """Every message sent in [time_s, end_s) waits an extra random delay in [min_s, max_s] (s).

    ``uniform`` on [min_s, max_s], or ``truncated_normal``: N(mean_s, std_s^2) truncated to [min_s, max_s].
    The bound ``max_s`` is what the effective delay bound of the certificates adds.
    """

    kind: Literal["jitter"]
    end_s: Seconds | None = None
    distribution: Literal["uniform", "truncated_normal"] = "uniform"
    max_s: Annotated[float, Field(gt=0, le=lim.DELAY_MAX_S)]
    min_s: DelayS = 0.0
    mean_s: Annotated[float, Field(ge=-lim.DELAY_MAX_S, le=lim.DELAY_MAX_S)] | None = None
    std_s: Annotated[float, Field(gt=0, le=lim.DELAY_MAX_S)] | None = None
    links: list[Link] | None = None
    directed: bool = False

    @model_validator(mode="after")
    def _check(self) -> JitterFault:
        if self.min_s >= self.max_s:
            raise ValueError(f"jitter.min_s: got {self.min_s}; must be below jitter.max_s = {self.max_s}")
        if self.distribution == "truncated_normal" and (self.mean_s is None or self.std_s is None):
            raise ValueError("jitter: distribution = 'truncated_normal' needs mean_s and std_s")
        if self.distribution == "uniform" and (self.mean_s is not None or self.std_s is not None):
            raise ValueError("jitter: mean_s and std_s belong to distribution = 'truncated_normal'")
        return self


class TopologySwitchFault(_Fault):
    """From ``time_s`` on the graph is ``topology`` (the same fields as ``[topology]``); a scheduled
    switch, so every agent knows it: links not in the new graph leave the law at once."""

    kind: Literal["topology_switch"]
    topology: TopologyConfig


FaultConfig = Annotated[UavLossFault | LinkDownFault | BurstLossFault | JitterFault | TopologySwitchFault,
                        Field(discriminator="kind")]


#: Default JSBSim rate (Hz), chosen from the convergence of the inner loops' step responses and of the paper's
#: runs at 120, 240, 480 and 960 Hz (``benchmarks/fdm_rate_study.py``; README "How it works"): at 480 Hz
#: every metric is within its tolerance of the 960 Hz value, at 240 Hz the lift loop's rise time is 30 ms
#: off, at 120 Hz the bank overshoot is 3 points high (the 25 ms servo spans only 3 steps).
DEFAULT_FDM_RATE_HZ = 480.0
#: Lowest JSBSim rate (Hz) flown: the lowest rate of that study. Below it the inner loops are not validated and
#: soon unstable: at 40 Hz the 25 ms servos and the lift loop diverge (the aircraft stalls in its identification).
MIN_FDM_RATE_HZ = 120.0


class FlightConfig(_Section):
    #: JSBSim rate (Hz); the inner loops (the model's JSBSim autopilot) run at this rate.
    fdm_rate_hz: float = DEFAULT_FDM_RATE_HZ
    origin_latitude_deg: float = Field(default=47.0, ge=-89, le=89)
    origin_longitude_deg: float = Field(default=8.0, ge=-180, le=180)
    #: Stop a run below this altitude (m above sea level).
    min_altitude_m: Coordinate = 50.0
    #: Reject initial states or offsets that put two UAVs closer than this (m).
    safety_distance_m: float = Field(default=10.0, ge=0, le=lim.POSITION_MAX_M)
    max_bank_deg: float = Field(default=35.0, gt=0, lt=80)
    #: The lift envelope (g): above 1 g to turn, below it to descend.
    max_load_factor: float = Field(default=2.0, gt=1, le=20)
    min_load_factor: float = Field(default=0.3, ge=0, lt=1)
    #: Guidance speed envelope (m/s): the law may not decelerate below / accelerate above these.
    #: ``None``: floor 1.1 x the 1-g stall speed, no ceiling (thrust-limited).
    min_speed_mps: Speed | None = None
    max_speed_mps: Speed | None = None
    #: Inner-loop lag compensation (s): the law sees the own state predicted this far ahead,
    #: qbar + tau pbar and pbar + tau (a - u0) with the measured acceleration a (a lead that cancels a
    #: first-order guidance/autopilot lag of tau; see cosim/coordinator.py). 0 disables it.
    lag_compensation_s: float = Field(default=0.1, ge=0, le=1)
    #: Worker processes that step the fleet, each a shard of the aircraft in lockstep with the loop
    #: (cosim/flight/shards.py); 1: every aircraft in this process. Unset: one per core for fleets of at least
    #: cosim.flight.shards.SHARD_MIN_FLEET aircraft (measured), else 1. Results are bit-identical either way.
    workers: int | None = Field(default=None, ge=1, le=256)

    @field_validator("fdm_rate_hz")
    @classmethod
    def _validated_rate(cls, v: float) -> float:
        if not v >= MIN_FDM_RATE_HZ:  # also refuses NaN
            raise ValueError(f"must be at least {MIN_FDM_RATE_HZ:g} Hz, the lowest rate at which the inner loops are "
                             "validated (benchmarks/fdm_rate_study.py); at 40 Hz the 25 ms servos and the lift loop "
                             f"diverge (the default is {DEFAULT_FDM_RATE_HZ:g} Hz)")
        return v


# ----- the air and the sensors (cosim.flight.environment, cosim.flight.sensors) ------------------------------
class ShearConfig(_Section):
    """Wind shear: how the steady wind's horizontal part varies with the height above ground h."""

    #: ``none``: uniform wind; ``power``: W (h / h_ref)^exponent; ``log``: W ln(h / z0) / ln(h_ref / z0).
    kind: Literal["none", "power", "log"] = "none"
    #: Height above ground (m) at which ``environment.wind_ned_mps`` holds (10 m: the meteorological standard).
    reference_height_m: Distance = 10.0
    #: Power-law (Hellmann) exponent: 1/7 over open terrain, about 0.1 over water, 0.25-0.4 over towns.
    exponent: float = Field(default=1.0 / 7.0, gt=0, lt=1)
    #: Roughness length z0 (m) of the logarithmic profile: 0.0002 water, 0.03 open terrain, 1 towns.
    roughness_m: Distance = 0.03

    @model_validator(mode="after")
    def _check(self) -> ShearConfig:
        if self.kind == "log" and self.roughness_m >= self.reference_height_m:
            raise ValueError(f"environment.shear.roughness_m: got {self.roughness_m}; must be below "
                             f"environment.shear.reference_height_m = {self.reference_height_m}")
        return self


class GustConfig(_Section):
    """A 1-cosine gust, A (1 - cos(2 pi (t - time_s) / D)) / 2 for t in [time_s, time_s + D], in the local NED
    frame (JSBSim's cosine gust)."""

    time_s: Seconds
    #: D (s); or give ``length_m``, the gust's length in the air (D = length / the reference's airspeed).
    duration_s: Duration | None = None
    length_m: Distance | None = None
    #: A, the peak gust velocity (m/s, NED: the direction the air moves towards).
    amplitude_ned_mps: VelocityVec
    #: The UAVs that fly through it (0-based); None: every UAV.
    agents: list[Annotated[int, Field(ge=0)]] | None = None

    @model_validator(mode="after")
    def _check(self) -> GustConfig:
        if (self.duration_s is None) == (self.length_m is None):
            raise ValueError("environment.gusts: give exactly one of duration_s and length_m")
        if not any(self.amplitude_ned_mps):
            raise ValueError("environment.gusts.amplitude_ned_mps: got [0, 0, 0]; a gust needs a non-zero amplitude")
        return self


class EnvironmentConfig(_Section):
    """The air (cosim/flight/environment.py explains the models). Default: still air."""

    #: Steady wind (m/s, NED, the direction the air moves towards: [0, 5, 0] blows towards the east), at the
    #: shear's reference height when ``shear.kind`` is not ``none``.
    wind_ned_mps: VelocityVec = [0.0, 0.0, 0.0]
    shear: ShearConfig = ShearConfig()
    #: MIL-F-8785C turbulence class: W20 = 15 / 30 / 45 kt at low altitude, exceedance 10^-2 / 10^-3 / 10^-5 above.
    turbulence: Literal["none", "light", "moderate", "severe"] = "none"
    #: JSBSim's Dryden forms: ``dryden`` (its MIL-STD-1797A discretisation) or ``tustin``.
    turbulence_model: Literal["dryden", "tustin"] = "dryden"
    #: Wind speed at 20 ft (m/s) replacing the class's W20; alone (``turbulence = "none"``) it picks the nearest
    #: class for the high-altitude intensities.
    windspeed_at_20ft_mps: Speed | None = None
    #: ``[[environment.gusts]]``: 1-cosine gusts (at most 4 per UAV, not overlapping in time on one UAV).
    gusts: list[GustConfig] = []

    @property
    def turbulence_class(self) -> str:
        """The class whose high-altitude curve applies (given, or the nearest to ``windspeed_at_20ft_mps``)."""
        if self.turbulence != "none" or self.windspeed_at_20ft_mps is None:
            return self.turbulence
        from cosim.flight.environment import severity_class

        return severity_class(self.windspeed_at_20ft_mps)

    @property
    def turbulence_w20_mps(self) -> float:
        """The wind speed at 20 ft (m/s) that sets the turbulence intensity (0: no turbulence)."""
        if self.windspeed_at_20ft_mps is not None:
            return float(self.windspeed_at_20ft_mps)
        from cosim.flight.environment import KT, SEVERITY

        return SEVERITY[self.turbulence][0] * KT if self.turbulence != "none" else 0.0

    @property
    def still(self) -> bool:
        """No wind, no turbulence, no gusts."""
        return not any(self.wind_ned_mps) and self.turbulence_w20_mps == 0 and not self.gusts


class GnssConfig(_Section):
    """GNSS-like position and velocity for the law and the network (cosim/flight/sensors.py)."""

    #: Fixes per second.
    rate_hz: Hz = 10.0
    #: Standard deviation of each fix's white error per axis: position (m), velocity (m/s).
    position_noise_m: Annotated[float, Field(ge=0, le=lim.POSITION_MAX_M)] = 0.0
    velocity_noise_mps: Annotated[float, Field(ge=0, le=lim.SPEED_MAX_MPS)] = 0.0
    #: Standard deviation of each UAV's constant error per axis, drawn once: position (m), velocity (m/s).
    position_bias_m: Annotated[float, Field(ge=0, le=lim.POSITION_MAX_M)] = 0.0
    velocity_bias_mps: Annotated[float, Field(ge=0, le=lim.SPEED_MAX_MPS)] = 0.0
    #: Age of a fix when it becomes usable (s).
    latency_s: float = Field(default=0.0, ge=0, le=5)
    #: Propagate the newest fix to the current time with its velocity (a minimal navigation filter); false:
    #: hold it as it is.
    extrapolate: bool = True


class InnerSensorConfig(_Section):
    """A sensor of the inner loops: white noise per FDM step and a constant per-UAV bias (standard deviations;
    units: see :mod:`cosim.flight.sensors`)."""

    noise_std: SensorStd = 0.0
    bias_std: SensorStd = 0.0


class AirspeedSensorConfig(InnerSensorConfig):
    """The pitot-static airspeed (m/s): noise, bias and a first-order lag (s; 0: none)."""

    lag_s: float = Field(default=0.0, ge=0, le=5)


class SensorsConfig(_Section):
    """What the aircraft measure (cosim/flight/sensors.py). Default: perfect sensing (every section absent)."""

    gnss: GnssConfig | None = None
    airspeed: AirspeedSensorConfig | None = None
    #: roll and pitch (rad)
    attitude: InnerSensorConfig | None = None
    #: body rates p, q, r (rad/s)
    rates: InnerSensorConfig | None = None
    #: angle of attack and sideslip (rad)
    flow_angles: InnerSensorConfig | None = None
    #: specific force Nx, Nz (g)
    accelerometers: InnerSensorConfig | None = None


#: Slowest reference airspeed (m/s) at which a gust's length is turned into its duration (length / airspeed).
MIN_GUST_AIRSPEED_MPS = 1.0


def check_environment(sc: Scenario) -> None:
    """Cross-checks of ``[environment]`` and ``[sensors]`` against the rest of the scenario (``ValueError``):
    gust UAVs exist, one UAV's gusts do not overlap (JSBSim runs one cosine gust at a time) and fit its gust
    slots, the GNSS rate fits the FDM rate."""
    from cosim.flight.environment import GUST_SLOTS, gust_duration_s, reference_airspeed_mps

    n = sc.agents.count
    env = sc.environment
    if env.gusts:
        airspeed = reference_airspeed_mps(sc)
        per_agent: dict[int, list[tuple[float, float]]] = {}
        for k, gust in enumerate(env.gusts):
            if gust.length_m is not None and not airspeed > MIN_GUST_AIRSPEED_MPS:
                raise ValueError(f"environment.gusts[{k}].length_m: got {gust.length_m}; a gust given by its length "
                                 f"needs the reference's airspeed (|p0 - wind| = {airspeed:.3g} m/s) above "
                                 f"{MIN_GUST_AIRSPEED_MPS:g} m/s to cross it: give duration_s instead")
            agents = gust.agents if gust.agents is not None else list(range(n))
            bad = [a for a in agents if a >= n]
            if bad:
                raise ValueError(f"environment.gusts[{k}].agents: got {bad}; UAVs are 0 to {n - 1} (0-based)")
            span = (float(gust.time_s), float(gust.time_s) + gust_duration_s(gust, airspeed))
            for a in agents:
                per_agent.setdefault(a, []).append(span)
        for a, spans in per_agent.items():
            spans.sort()
            if len(spans) > GUST_SLOTS:
                raise ValueError(f"environment.gusts: UAV {a} (0-based) flies {len(spans)} gusts; at most {GUST_SLOTS}")
            for (s0, e0), (s1, _) in itertools.pairwise(spans):
                if s1 < e0:
                    raise ValueError(f"environment.gusts: two gusts on UAV {a} (0-based) overlap ({s0:g}-{e0:g} s "
                                     f"and from {s1:g} s); JSBSim runs one cosine gust at a time")
    gnss = sc.sensors.gnss
    if gnss is not None and gnss.rate_hz > sc.flight.fdm_rate_hz:
        raise ValueError(f"sensors.gnss.rate_hz: got {gnss.rate_hz}; must not exceed flight.fdm_rate_hz = "
                         f"{sc.flight.fdm_rate_hz}")


class IntegrationConfig(_Section):
    #: Fixed step of the reference (ideal) simulation (s).
    dt_s: Annotated[float, Field(gt=0, le=1)] = 0.01
    #: Rate of the saved time series (Hz); both models are sampled on the same grid.
    output_rate_hz: Hz = 20.0

    def sample_count(self, duration_s: float) -> int:
        """T, the number of samples of :meth:`output_times`."""
        return math.floor(duration_s * self.output_rate_hz + 1e-9) + 1

    def output_times(self, duration_s: float) -> np.ndarray:
        """The common sample grid ``(T,)``: 0, 1/rate, ... up to the duration (s)."""
        return np.arange(self.sample_count(duration_s)) / self.output_rate_hz


class MonitorsConfig(_Section):
    """The in-flight monitors' parameters (definitions in :mod:`cosim.monitors`)."""

    #: Convergence tolerance on the worst agent's formation error (m).
    tolerance_m: Distance = 1.0
    #: A model converged only if its error stayed below the tolerance for at least this long (s) before the
    #: end, or for the whole run: a dip into the band in the run's last seconds is no evidence that it
    #: settled. Long against the law's slowest oscillation (periods of 3-9 s for gains near 1) and the ~3 s
    #: correlation of the error in turbulence; raise it for slower loops.
    settle_dwell_s: Seconds = 10.0
    #: A loss of separation below ``flight.safety_distance_m``: ``record`` it and go on, or ``stop`` the flight.
    on_separation: Literal["record", "stop"] = "record"
    #: Divergence (cosim.monitors): window W (s); growth G of the error envelope per window in 2 consecutive
    #: windows, or 5 % growth in each of ``divergence_windows`` windows; and the envelope above
    #: ``divergence_factor`` x max(initial error, tolerance).
    divergence_window_s: Duration = 15.0
    divergence_growth: float = Field(default=2.0, gt=1)
    divergence_windows: int = Field(default=4, ge=2)
    divergence_factor: float = Field(default=3.0, ge=1)
    #: Speed (m/s) and altitude (m) beyond which a flown model diverged; None: twice the fastest initial or
    #: reference speed (cosim.monitors.OVERSPEED_FACTOR), and 1000 m above the highest start.
    max_speed_mps: Speed | None = None
    max_altitude_m: Coordinate | None = None
    #: The final window (s; at least a quarter of the run) over which saturation and oscillation are judged.
    final_window_s: Duration = 20.0
    #: Share of the final window at a limit or stop that counts as sustained saturation.
    saturation_share: float = Field(default=0.5, gt=0, le=1)
    #: Peak-to-peak bank oscillation (deg) that counts as a limit cycle.
    oscillation_bank_deg: Pos = 10.0
    #: Peak-to-peak load-factor oscillation (g) that counts as a pitch limit cycle (if periodic, cosim.monitors).
    oscillation_load_g: Pos = 0.2


class CertificateConfig(_Section):
    """How the gains are certified (one budget, one answer: ``cosim run``, ``cosim certify``, sweeps and the
    report all use these)."""

    #: Time budget per criterion (s): an LMI predicted to take longer is reported ``skipped``.
    budget_s: float = Field(default=60.0, gt=0, le=86400)
    #: Criteria to run (default all): paper, delay_independent, jensen, wirtinger, small_gain.
    criteria: list[Literal["paper", "delay_independent", "jensen", "wirtinger", "small_gain"]] | None = None
    #: Search each criterion's largest certified delay bound d* (one bisection of LMI solves per loop; the
    #: status at the scenario's d and the small-gain decay rate are always computed). ``cosim certify SCENARIO``
    #: searches it whatever this says (the statuses, the verdict, are the same).
    max_delay: bool = False


def plain_name(v: str) -> str:
    """``v`` if it can name an output folder (a scenario's reports/<name>, a sweep's, a sweep part's): it must
    not climb out of its parent or nest, and must fit a file system's name (else ``ValueError``)."""
    if not v or v in (".", "..") or any(c in v for c in "/\\\0") or v != v.strip() or not v.isprintable():
        raise ValueError("must be a plain folder name (it names the output folder): no '/' or '\\', no control "
                         "characters or surrounding spaces, not empty, '.' or '..'")
    if len(v.encode()) > MAX_NAME_BYTES:
        raise ValueError(f"is {len(v.encode())} bytes long; at most {MAX_NAME_BYTES} (it names the output folder "
                         "and files; most file systems allow 255 bytes a name)")
    return v


#: Longest scenario name (bytes, UTF-8): it names reports/<name> and sweep run folders, with room left for a
#: sweep's run suffix within the 255 bytes most file systems allow a name.
MAX_NAME_BYTES = 128


class Scenario(_Section):
    """A complete experiment. Build with :func:`load_scenario` or ``Scenario.model_validate(dict)``."""

    name: str = "scenario"
    description: str = ""
    seed: int = Field(default=0, ge=0)
    duration_s: Duration = 60.0
    #: ``reference``: ideal model only; ``both``: JSBSim co-simulation and its reference run.
    model: Literal["reference", "both"] = "both"
    agents: AgentsConfig
    topology: TopologyConfig = TopologyConfig()
    control: ControlConfig = ControlConfig()
    reference: ReferenceConfig = ReferenceConfig()
    delay: DelayConfig = DelayConfig()
    initial: InitialConfig = InitialConfig()
    network: NetworkConfig = NetworkConfig()
    flight: FlightConfig = FlightConfig()
    integration: IntegrationConfig = IntegrationConfig()
    certificate: CertificateConfig = CertificateConfig()
    monitors: MonitorsConfig = MonitorsConfig()
    #: The network's fault timeline, ``[[faults]]`` (see :mod:`cosim.network.faults`).
    faults: list[FaultConfig] = []
    #: The air the JSBSim and point-mass runs fly through (the ideal reference flies in none).
    environment: EnvironmentConfig = EnvironmentConfig()
    #: What the aircraft measure (default: perfect sensing).
    sensors: SensorsConfig = SensorsConfig()

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v: str) -> str:
        return plain_name(v)

    @model_validator(mode="after")
    def _cross_checks(self) -> Scenario:
        n = self.agents.count
        if self.initial.kind == "explicit":
            for key in ("positions_m", "velocities_mps"):
                rows = getattr(self.initial, key)
                if len(rows) != n:
                    raise ValueError(f"initial.{key}: got {len(rows)} rows; needs agents.count = {n}")
        if self.control.control_rate_hz > self.flight.fdm_rate_hz:
            raise ValueError(
                f"control.control_rate_hz: got {self.control.control_rate_hz}; must not exceed "
                f"flight.fdm_rate_hz = {self.flight.fdm_rate_hz}"
            )
        if self.network.broadcast_rate_hz > self.flight.fdm_rate_hz:
            raise ValueError(
                f"network.broadcast_rate_hz: got {self.network.broadcast_rate_hz}; must not exceed "
                f"flight.fdm_rate_hz = {self.flight.fdm_rate_hz}"
            )
        if self.delay.max_delay_s < 2 * self.integration.dt_s and self.delay.kind != "none":
            raise ValueError(
                f"delay.max_delay_s: got {self.delay.max_delay_s}; must be at least twice integration.dt_s "
                f"= {self.integration.dt_s}"
            )
        if n > 1 and self.flight.safety_distance_m > 0:
            i, j, dist = closest_pair(np.asarray(self.agents.offsets_m))
            if dist < self.flight.safety_distance_m:
                raise ValueError(
                    f"agents.offsets_m: UAVs {i + 1} and {j + 1} are {dist:.2f} m apart in the formation; "
                    f"must be at least flight.safety_distance_m = {self.flight.safety_distance_m}"
                )
        # Building the graph validates it (connectivity is not required: alpha > 0 pins every agent).
        graph = self.topology.build(n)
        check_time_steps(self, graph.adjacency)
        check_run_memory(self, graph.adjacency)
        check_monitor_limits(self)
        return self

    @model_validator(mode="after")
    def _check_faults(self) -> Scenario:
        from cosim.network.faults import check_faults

        check_faults(self)
        return self

    @model_validator(mode="after")
    def _check_environment(self) -> Scenario:
        check_environment(self)
        return self

    # ----- derived quantities -------------------------------------------------
    def build_topology(self) -> topo.Topology:
        return self.topology.build(self.agents.count)

    @property
    def offsets(self) -> np.ndarray:
        """Formation offsets c_i, shape ``(n, 3)`` (m, NED)."""
        return np.asarray(self.agents.offsets_m, dtype=float)

    def reference_state(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q0(t), p0(t), u0(t), each of shape ``t.shape + (3,)``."""
        t = np.asarray(t, dtype=float)[..., None]
        q00 = np.asarray(self.reference.position_m)
        p00 = np.asarray(self.reference.velocity_mps)
        u0 = np.asarray(self.reference.acceleration_mps2)
        return q00 + p00 * t + 0.5 * u0 * t**2, p00 + u0 * t, np.broadcast_to(u0, (*t.shape[:-1], 3)).copy()

    def rng(self, stream: str) -> np.random.Generator:
        """An independent, reproducible generator per named stream (``initial``, ``delay``, ``network``)."""
        key = int.from_bytes(stream.encode()[:8].ljust(8, b"\0"), "little")
        return np.random.default_rng(np.random.SeedSequence([self.seed, key]))

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Initial positions and velocities, each ``(n, 3)`` (m, m/s; NED)."""
        ic = self.initial
        n = self.agents.count
        rng = self.rng("initial")
        if ic.kind == "explicit":
            q = np.asarray(ic.positions_m, dtype=float)
            p = np.asarray(ic.velocities_mps, dtype=float)
        else:
            q = rng.uniform(ic.position_min_m, ic.position_max_m, size=(n, 3))
            if ic.kind == "box":
                p = rng.uniform(ic.velocity_min_mps, ic.velocity_max_mps, size=(n, 3))
            else:
                speed = rng.uniform(*ic.speed_range_mps, size=n)
                p0 = np.asarray(self.reference.velocity_mps)
                base_course = np.arctan2(p0[1], p0[0])
                course = base_course + np.deg2rad(rng.uniform(*ic.course_range_deg, size=n))
                p = np.stack([speed * np.cos(course), speed * np.sin(course), np.zeros(n)], axis=1)
        if ic.relative_to == "slot":
            q0, _, _ = self.reference_state(0.0)
            q = q + q0 + self.offsets
        return q, p

    def to_toml_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude_none=True)


# ----- sizes and time steps a run can honour (called by Scenario's cross-checks) -------------------------
def fastest_mode_rad_s(adjacency: np.ndarray, alpha: float, gamma: float) -> tuple[float, float]:
    """The fastest mode of the undelayed closed loop: ``(|s| in rad/s, lam)``.

    Per axis the undelayed loop is ``eps' = E eps`` with E built on ``L + alpha I`` (THEORY.md 1); in the
    eigenbasis of ``L + alpha I`` it splits into modes ``s^2 + gamma lam s + lam = 0``, one per eigenvalue
    lam. ``|s|`` grows with lam (``sqrt(lam)`` for a complex pair, ``(gamma lam + sqrt(gamma^2 lam^2 -
    4 lam)) / 2`` for the fast real root), so the fastest mode is that of the largest eigenvalue. With a
    delay the instantaneous part of the loop is the own-state feedback ``k_i = deg_i + alpha <= lam``, so
    this bound covers the delayed loop too (conservatively, by less than a factor 2).

    Parameters
    ----------
    adjacency : ndarray, shape (n, n)
        Weighted adjacency of the graph.
    alpha, gamma : float
        The law's gains (> 0).
    """
    lap = np.diag(adjacency.sum(axis=1)) - adjacency
    lam = float(np.linalg.eigvalsh(lap).max()) + alpha
    disc = (gamma * lam) ** 2 - 4.0 * lam
    speed = 0.5 * (gamma * lam + math.sqrt(disc)) if disc > 0 else math.sqrt(lam)
    return speed, lam


def check_monitor_limits(sc: Scenario) -> None:
    """Refuse speed and altitude limits of the monitors that the start already breaks (``ValueError``): the
    run would only report "diverged at 0 s"."""
    cfg = sc.monitors
    if cfg.max_speed_mps is None and cfg.max_altitude_m is None:
        return
    q, p = sc.initial_state()
    speeds = [float(np.max(np.linalg.norm(p, axis=1))), float(np.linalg.norm(sc.reference.velocity_mps))]
    if cfg.max_speed_mps is not None and max(speeds) >= cfg.max_speed_mps:
        raise ValueError(f"monitors.max_speed_mps: got {cfg.max_speed_mps:g}; the start already flies at "
                         f"{max(speeds):.4g} m/s: it must be above every initial and reference speed")
    top = float(np.max(-q[:, 2]))
    if cfg.max_altitude_m is not None and top >= cfg.max_altitude_m:
        raise ValueError(f"monitors.max_altitude_m: got {cfg.max_altitude_m:g}; a UAV starts at {top:.4g} m: it "
                         "must be above every initial altitude")


def check_time_steps(sc: Scenario, adjacency: np.ndarray) -> None:
    """Refuse steps longer than the shortest time scale the run must resolve (``ValueError``).

    The rule: ``integration.dt_s * |s| <= 1`` for the fastest mode ``s`` of the loop
    (:func:`fastest_mode_rad_s`), i.e. the step is no longer than the fastest time constant. RK4 is
    stable for every ``|h s| <= 2.6`` in the left half-plane (its stability boundary comes closest to
    the origin there, at 2.62; 2.79 on the real axis, 2.83 on the imaginary one), so the rule keeps a
    factor 2.6 from instability, and at ``|h s| = 1`` its per-step amplification is within 2 % of
    ``exp(h s)`` (1.9 % at ``h s = -1``: the decay rate of that mode is 1.9 % off, the slower modes far
    less); beyond it the reference run is a numerical artefact, not the model (``dt_s = 10``
    "completed" with nonsense).
    The delay is the other scale: the Hermite history needs ``delay.max_delay_s >= 2 dt_s`` (checked
    above). The JSBSim run holds the law for ``1 / control.control_rate_hz``: a zero-order hold that
    long discretises the same loop, so the control period obeys the same rule.
    """
    shortest = 2.0 / sc.integration.output_rate_hz  # an output sample after the start: a run to judge
    if sc.model == "both":
        shortest = max(shortest, 1.0 / sc.control.control_rate_hz)
    if sc.duration_s < shortest:
        raise ValueError(f"duration_s: got {sc.duration_s:g}; must be at least {shortest:g} s (two output samples "
                         f"at integration.output_rate_hz = {sc.integration.output_rate_hz:g} Hz and one control "
                         "period): nothing could be judged in a shorter run")
    speed, lam = fastest_mode_rad_s(adjacency, sc.control.alpha, sc.control.gamma)
    scale = 1.0 / speed
    why = (f"the loop's fastest time scale 1/|s| = {scale:.3g} s (s^2 + gamma lam s + lam = 0 with "
           f"lam = {lam:.4g}, the largest eigenvalue of L + alpha I, alpha = {sc.control.alpha:g}, "
           f"gamma = {sc.control.gamma:g})")
    if sc.integration.dt_s > scale:
        raise ValueError(f"integration.dt_s: got {sc.integration.dt_s}; must be at most {why}")
    period = 1.0 / sc.control.control_rate_hz
    if sc.model == "both" and period > scale:
        raise ValueError(f"control.control_rate_hz: got {sc.control.control_rate_hz}; its period "
                         f"{period:.3g} s must be at most {why}")


#: Floats stored per (output sample, agent) by each model's trajectory: q, p, u (3 each) for the
#: reference; the JSBSim run adds its channels (``cosim.coordinator``: 13 state, 4 wind, 8 command and 8 flag
#: channels; ``tests/test_bad_inputs.py`` keeps this in step).
REFERENCE_FLOATS = 9
JSBSIM_FLOATS = 9 + 33
#: Bytes per integration step for the arrays indexed by step (the reference's segment tables) and per
#: FDM step (the co-simulation's boolean tick masks, one byte per step each for broadcasts and control).
BYTES_PER_RK4_STEP = 32
BYTES_PER_FDM_STEP = 2
#: Floats per (sample, agent) of the summary's temporaries per model (errors, norms, reference states).
METRIC_FLOATS = 12
#: Nodes the reference's ring buffer keeps beyond the delay: a chunk of at most 512 steps and a margin.
RING_EXTRA_NODES = 520


def run_memory_bytes(sc: Scenario, adjacency: np.ndarray) -> dict[str, float]:
    """Estimated peak memory of one run of ``sc`` (bytes), by part.

    ``arrays``: the trajectories ``(T, n, 9)`` (+ ``(T, n, 34)`` for JSBSim), the delays on every link
    at every sample ``(T, n, n)`` and ``(T, E)``, with T output samples, n agents and E directed links;
    ``table``: saving builds one row per (sample, agent) with every column (``RunResult.to_pandas``),
    and parquet converts it once more (two copies); ``ring``: the reference's history buffer, 9 floats
    per agent and node, ``d / dt`` nodes plus a chunk; ``steps``: the per-step index arrays;
    ``metrics``: the summary's temporaries (position and velocity errors and their norms per model).

    Measured peak resident memory of ``cosim.api.run`` with saving, against this estimate: 270 MB vs
    281 MB (100 UAVs on a ring, 1001 samples) and 263 MB vs 266 MB (3 UAVs, 200001 samples).
    """
    n = sc.agents.count
    links = int(np.count_nonzero(adjacency))
    samples = sc.integration.sample_count(sc.duration_s)
    both = sc.model == "both"
    per_sample = n * (REFERENCE_FLOATS + (JSBSIM_FLOATS if both else 0) + n) + links
    columns = 2 + REFERENCE_FLOATS + (JSBSIM_FLOATS if both else 0) + n
    d = sc.delay.max_delay_s if sc.delay.kind != "none" else 0.0
    rk4_steps = sc.duration_s / sc.integration.dt_s
    fdm_steps = sc.duration_s * sc.flight.fdm_rate_hz if both else 0.0
    return {
        "arrays": 8.0 * samples * per_sample,
        "table": 2 * 8.0 * samples * n * columns,
        "ring": 8.0 * 9 * n * (d / sc.integration.dt_s + RING_EXTRA_NODES),
        "steps": BYTES_PER_RK4_STEP * rk4_steps + BYTES_PER_FDM_STEP * fdm_steps,
        "metrics": 8.0 * METRIC_FLOATS * samples * n * (2 if both else 1),
    }


def check_run_memory(sc: Scenario, adjacency: np.ndarray) -> None:
    """Refuse a run whose estimated memory (:func:`run_memory_bytes`) exceeds the budget
    (:func:`cosim.resources.memory_budget_bytes`), naming the size that drives it."""
    from cosim.resources import check_memory

    parts = run_memory_bytes(sc, adjacency)
    biggest = max(parts, key=parts.get)
    rate, dt = sc.integration.output_rate_hz, sc.integration.dt_s
    field, value, part = {
        "arrays": ("duration_s", f"{sc.duration_s:g} s at integration.output_rate_hz = {rate:g} Hz", "the time series"),
        "table": ("duration_s", f"{sc.duration_s:g} s at integration.output_rate_hz = {rate:g} Hz", "the saved table"),
        "metrics": ("duration_s", f"{sc.duration_s:g} s at integration.output_rate_hz = {rate:g} Hz", "the metrics"),
        "ring": ("integration.dt_s", dt, "the delay history"),
        "steps": ("duration_s", f"{sc.duration_s:g} s in steps of {dt:g} s", "the per-step tables"),
    }[biggest]
    what = (f"the run ({sc.integration.sample_count(sc.duration_s)} samples, {sc.agents.count} UAVs; mostly "
            f"{part})")
    check_memory(field, value, sum(parts.values()), what)


def format_validation_error(exc: ValidationError, source: str = "scenario", keys_doc: str = "cosim/scenario.py",
                            model: type[BaseModel] | None = None) -> str:
    """Every problem on one line, ``"; "``-separated: field path, what is allowed, value received.

    One line because a terminal, a log and a CI summary all show one line well; the field paths are
    dotted (``delay.max_rate``) as in the file. Unknown keys are listed together, with the keys their section
    allows (when ``model``, the validated model class, is given) and ``keys_doc``, the module that documents
    them.
    """
    problems, unknown = [], []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])
        if err["type"] == "extra_forbidden":
            unknown.append(loc)
            continue
        msg = err["msg"].removeprefix("Value error, ")
        value = err.get("input")
        shown = "" if err["type"] in ("missing",) or isinstance(value, dict) else f" (got {_short(value)})"
        # a cross-check names its own field at the start of its message: no location, or the section's
        named = not loc or msg.startswith((f"{loc}.", f"{loc}:"))
        problems.append(f"{msg}{shown}" if named else f"{loc}: {msg}{shown}")
    if unknown:
        sections = {}  # section -> its allowed keys, in the order the unknown keys name them
        for loc in unknown:
            keys = _section_keys(model, loc)
            if keys:
                section = loc.rpartition(".")[0]
                sections[f"[{section}]" if section else "the top level"] = keys
        where = "".join(f"; {name} allows {', '.join(keys)}" for name, keys in sections.items())
        problems.insert(0, f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} (check the "
                           f"spelling{where}; {keys_doc} documents the allowed keys)")
    count = f"{len(problems)} problems: " if len(problems) > 1 else ""
    return f"{source}: {count}" + "; ".join(problems)


def _section_keys(model: type[BaseModel] | None, dotted: str) -> list[str]:
    """The keys allowed beside the unknown key ``dotted`` (its section's fields), or [] when the section's model
    cannot be followed (a union of several models)."""
    for part in dotted.split(".")[:-1]:
        if model is None:
            return []
        if part.isdigit():  # an index into a list of sections: the list's element model, resolved already
            continue
        info = model.model_fields.get(part)
        if info is None:
            return []
        candidates = [t for t in _flat_types(info.annotation) if isinstance(t, type) and issubclass(t, BaseModel)]
        model = candidates[0] if len(candidates) == 1 else None
    return sorted(model.model_fields) if model is not None else []


def _flat_types(annotation: Any) -> list[Any]:
    """The classes inside an annotation (``X | None``, ``list[X]``, ``Annotated[X, ...]``)."""
    import typing

    args = typing.get_args(annotation)
    if not args:
        return [annotation]
    return [t for a in args for t in _flat_types(a)]


def _short(value: Any, limit: int = 200) -> str:
    """``repr(value)``, cut to ``limit`` characters (a 1000-row offsets list is not a message)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 5] + " ...]"


class ScenarioError(InputError):
    """A scenario failed validation; ``str()`` lists every problem."""

    def __init__(self, message: str):
        ValueError.__init__(self, message)
        self.field, self.value, self.allowed = "scenario", None, message


def scenario_from_dict(data: dict[str, Any], source: str = "scenario") -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(format_validation_error(exc, source, model=Scenario)) from None
    except InputError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


#: Largest scenario or sweep file read (bytes): the largest shipped file is about 3 kB, and a 1000-agent
#: scenario with explicit states about 200 kB; anything far larger is not a scenario (a wrong file).
MAX_TOML_BYTES = 16 * 1024**2


def read_toml(path: Path, field: str) -> dict[str, Any]:
    """The parsed TOML file.

    A missing file, a folder, an empty or huge file, bytes that are not UTF-8 (e.g. a binary file) and
    bad TOML are each an :class:`InputError` on ``field`` that names the file.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(field, str(path), "must be a TOML file, not a folder")
    if not path.is_file():
        raise InputError(field, str(path), "must be an existing TOML file")
    try:
        size = path.stat().st_size
        if size > MAX_TOML_BYTES:
            raise InputError(field, str(path), f"is {size / 1024**2:.3g} MiB; a TOML file of at most "
                             f"{MAX_TOML_BYTES // 1024**2} MiB is expected (is it the right file?)")
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(field, str(path), f"must be a readable file ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(field, str(path), f"must be UTF-8 text (TOML); byte {exc.start} is not "
                         "(a binary file?)") from None
    if not text.strip():
        raise InputError(field, str(path), "is empty; must be a TOML file (see scenarios/ for examples)")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(field, str(path), f"must be valid TOML ({exc})") from None


def refuse_sweep_file(data: dict[str, Any], path: Path, field: str,
                      advice: str = "run it with `cosim sweep`, or give a scenario file (see scenarios/)") -> None:
    """Raise :class:`InputError` on ``field`` when the TOML ``data`` read from ``path`` is a sweep file, not a
    scenario (it has base/grid/cases/parts and no agents); ``advice`` says what to do."""
    if "agents" not in data and any(key in data for key in ("base", "grid", "cases", "parts")):
        raise InputError(field, str(path), f"is a sweep file (it has base/grid/cases/parts): {advice}")


def load_scenario(path: str | Path, overrides: dict[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario TOML file; ``overrides`` maps dotted keys to values."""
    path = Path(path)
    data = read_toml(path, "scenario")
    refuse_sweep_file(data, path, "scenario")
    if overrides:
        data = apply_overrides(data, overrides)
    return scenario_from_dict(data, str(path))


def apply_overrides(data: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """Return a copy of ``data`` with dotted keys (``delay.max_delay_s``) replaced."""
    import copy

    out = copy.deepcopy(data)
    for dotted, value in overrides.items():
        node = out
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node.setdefault(key, {})
            if not isinstance(node, dict):
                raise InputError(dotted, value, f"'{key}' is not a section")
        node[leaf] = value
    return out
