"""Guidance: a virtual acceleration u (the double integrator's q'') -> wind-axis bank, lift, thrust.

The paper's 3-DOF point-mass model of agent i (written here in NED, z down; gamma > 0 climbs)::

    q'     = V [cos(gamma) cos(chi), cos(gamma) sin(chi), -sin(gamma)]
    V'     = -g sin(gamma) + (T - D) / m
    chi'   = L sin(mu) / (m V cos(gamma))
    gamma' = (L cos(mu) - m g cos(gamma)) / (m V)

Differentiating q' gives ``q'' = V' t + V cos(gamma) chi' e_chi + V gamma' e_gamma`` with the unit
vectors ``t`` (along the velocity), ``e_chi = [-sin chi, cos chi, 0]`` (horizontal, to the right)
and ``e_gamma = dt/dgamma = [-sin g cos chi, -sin g sin chi, -cos g]`` (up, normal to t). A
desired acceleration u therefore splits into

* along-track ``a_t = u . t``          -> ``T = m (a_t + g sin gamma) + D``
* normal plane ``(a_chi, a_gamma)``    -> ``L sin mu = m a_chi``, ``L cos mu = m (a_gamma + g cos gamma)``

so ``L = m sqrt(a_chi^2 + (a_gamma + g cos gamma)^2)`` and ``mu = atan2(a_chi, a_gamma + g cos gamma)``.
Given the angle of attack alpha, the thrust is taken along the body axis instead (a propeller UAV at
alpha ~ 6 deg: T sin(alpha) is about 1 % of the weight): ``T cos(alpha)`` replaces T in V' and the
wing lift is the required normal force minus ``T sin(alpha)``.

Limits, applied in this order (each raises its saturation flag):

0. feasible set, in the level frame of the current heading: the horizontal along-heading part of u
   is clipped to what thrust and drag can give in level flight, ``[(T_min - D)/m, (T_max - D)/m]``
   (flag ``sat_thrust``); the horizontal cross part to ``g tan(mu_max)`` (``sat_bank``); the vertical
   part to ``[-(1 - n_min) g, (n_max - 1) g]`` (``sat_load``). Why: the exact inverse below rotates the
   velocity to realise any acceleration. Asked to brake far harder than drag allows (the paper's
   gains ask for over 100 m/s^2 at 100 m of formation error), it banks and pitches the path down, and
   on an inclined path the unreachable braking demand has a normal component that steepens the dive:
   without this step JSBSim runs of ``scenarios/paper.toml`` dived from 300 m into the 100 m floor in
   4 of 8 seeds. Clipped to what the aircraft can do, the along-track demand no longer leaks into the
   flight path, and height keeping wins;
1. speed envelope (optional): the along-track acceleration is bounded by ``(V_min - V)/tau_v`` below
   and ``(V_max - V)/tau_v`` above, so the law can never decelerate the aircraft into a stall;
2. bank ``|mu| <= mu_max``: the bank is clipped and the lift re-chosen to keep the *vertical* part
   ``L cos mu`` (height keeping has priority over turning -- safer near the ground);
3. thrust ``T_min <= T <= T_max``: in the co-simulation T_max is the aircraft's measured full-throttle
   thrust at the current airspeed and T_min = 0 (no reverse thrust); the unclipped demand is returned
   as ``demand_thrust_n``;
4. load factor ``n_min <= L / (m g) <= n_max`` (n_max may be lowered per agent, e.g. by the stall
   margin ``(V / V_s1)^2``).

Air-relative in wind. Lift, drag and thrust are set by the motion through the air: the point-mass equations
above hold for the air-relative velocity V_a = q' - W (airspeed V, course chi, flight path gamma of V_a), and
the commanded u is an inertial (ground) acceleration, q'' = V_a' + W'. In a steady wind W' = 0, so the air
and ground accelerations are equal and the same inversion applies with the path frame of V_a: the
co-simulation passes ``velocity_ned = p - W(h)``, the measured ground velocity less the mean wind at the
aircraft's altitude (steady wind and shear, :class:`cosim.flight.environment.MeanWind`; as from a wind
estimator averaging GNSS velocity minus air velocity over longer than the turbulence's correlation times).
The along-track axis, the bank's turn plane and the speed envelope are then the air-relative ones, and the
speed floor is on airspeed, as stall demands. Step 0's feasible box alone stays in the frame of the ground
track (``track_velocity_ned``): it chooses the direction of a demand the aircraft cannot meet, and in a crab
the heading and the track differ by the crab angle, so a braking demand of 100 m/s^2 (the paper's gains at
100 m of error) would project 25 m/s^2 across the heading at 14 deg of crab and become a full-bank turn; the
paper's experiment in a 5 m/s crosswind then flew 400 m circles instead of converging. Clipped along the
track, the demand keeps the law's direction, and the air-frame limits (thrust, bank, load factor) still apply
in steps 2-4. Turbulence and gusts are disturbances guidance does not know
(they appear through the measured airspeed and angle of attack only), and the small W' of a climb through a
shear (dW/dh h') is neglected. The formation law and its u stay ground-relative. In still air W = 0 and
nothing changes. This module needs no change for it: its velocity argument is the air-relative velocity.

Everything is vectorised over agents: inputs ``(n, 3)`` / ``(n,)``, outputs ``(n,)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from cosim.errors import InputError
from cosim.flight.units import G0


@dataclass(frozen=True)
class GuidanceLimits:
    """Limits of the mapping (SI, radians).

    Attributes:
        max_bank_rad: largest wind-axis bank magnitude, in (0, pi/2).
        max_load_factor: largest L / (m g), > 1.
        min_load_factor: smallest L / (m g), >= 0 and below max_load_factor.
        max_thrust_n: largest thrust (N), scalar or per agent ``(n,)``.
        min_thrust_n: smallest thrust (N), usually 0 (no reverse thrust).
        speed_time_constant_s: tau_v of the speed envelope (s).
        g_mps2: gravity (m/s^2).
    """

    max_bank_rad: float
    max_load_factor: float
    min_load_factor: float
    max_thrust_n: float | np.ndarray = np.inf
    min_thrust_n: float = 0.0
    speed_time_constant_s: float = 2.0
    g_mps2: float = G0

    def __post_init__(self) -> None:
        if not 0 < self.max_bank_rad < np.pi / 2:
            raise InputError("guidance.max_bank_rad", self.max_bank_rad, "must be in (0, pi/2)")
        if not self.max_load_factor > 1:
            raise InputError("guidance.max_load_factor", self.max_load_factor, "must be > 1")
        if not 0 <= self.min_load_factor < 1:
            raise InputError("guidance.min_load_factor", self.min_load_factor, "must be in [0, 1)")
        if np.any(np.asarray(self.max_thrust_n) <= self.min_thrust_n):
            raise InputError(
                "guidance.max_thrust_n", self.max_thrust_n, f"must exceed min_thrust_n = {self.min_thrust_n}"
            )
        if not self.speed_time_constant_s > 0:
            raise InputError("guidance.speed_time_constant_s", self.speed_time_constant_s, "must be > 0")

    @classmethod
    def from_flight(cls, flight, max_thrust_n: float | np.ndarray = np.inf) -> GuidanceLimits:
        """Limits from a scenario's :class:`cosim.scenario.FlightConfig` and the motor's thrust limit."""
        return cls(
            max_bank_rad=float(np.deg2rad(flight.max_bank_deg)),
            max_load_factor=float(flight.max_load_factor),
            min_load_factor=float(flight.min_load_factor),
            max_thrust_n=max_thrust_n,
        )


class GuidanceCommand(NamedTuple):
    """Output of :meth:`Guidance.command`, every field ``(n,)``."""

    bank_rad: np.ndarray
    lift_n: np.ndarray
    thrust_n: np.ndarray
    sat_bank: np.ndarray
    sat_load: np.ndarray
    sat_thrust: np.ndarray
    sat_speed: np.ndarray
    #: the thrust the along-track balance of the law's u asks for, before any limit (N); ``thrust_n``
    #: is what is sent, and ``sat_thrust`` marks where the limits (step 0 or 3) changed it.
    demand_thrust_n: np.ndarray | None = None
    #: the along-track acceleration ``thrust_n`` gives with the drag passed in (m/s^2): the airspeed rate
    #: an autopilot's speed loop is asked for (equal to the law's, once limited, whenever the thrust is not
    #: clipped)
    accel_along_mps2: np.ndarray | None = None


def flight_angles(velocity_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed V (m/s), course chi (rad, from north, east positive) and flight-path angle gamma (rad,
    climb positive) from NED velocities ``(n, 3)``."""
    v = np.asarray(velocity_ned, dtype=float)
    horizontal = np.hypot(v[..., 0], v[..., 1])
    return np.sqrt(horizontal**2 + v[..., 2] ** 2), np.arctan2(v[..., 1], v[..., 0]), np.arctan2(-v[..., 2], horizontal)


def path_axes(chi: np.ndarray, gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors ``t``, ``e_chi``, ``e_gamma`` (NED), each ``(n, 3)``, of the path frame."""
    cc, sc, cg, sg = np.cos(chi), np.sin(chi), np.cos(gamma), np.sin(gamma)
    shape = (*np.shape(cc), 3)
    t, e_chi, e_gamma = np.empty(shape), np.zeros(shape), np.empty(shape)  # filled in place: np.stack cost more
    t[..., 0], t[..., 1], t[..., 2] = cg * cc, cg * sc, -sg
    e_chi[..., 0], e_chi[..., 1] = -sc, cc
    e_gamma[..., 0], e_gamma[..., 1], e_gamma[..., 2] = -sg * cc, -sg * sc, -cg
    return t, e_chi, e_gamma


class Guidance:
    """Maps virtual accelerations to (mu, L, T) under :class:`GuidanceLimits`.

    Args:
        limits: the limits (stored; the work happens in :meth:`command`).
    """

    def __init__(self, limits: GuidanceLimits):
        self.limits = limits

    def command(
        self,
        u: np.ndarray,
        velocity_ned: np.ndarray,
        drag_n: np.ndarray,
        mass_kg: np.ndarray,
        *,
        max_load_factor: np.ndarray | None = None,
        max_thrust_n: np.ndarray | None = None,
        min_speed_mps: np.ndarray | None = None,
        max_speed_mps: np.ndarray | None = None,
        alpha_rad: np.ndarray | None = None,
        track_velocity_ned: np.ndarray | None = None,
    ) -> GuidanceCommand:
        """Bank, lift and thrust that make the point mass accelerate at ``u``.

        Args:
            u: ``(n, 3)`` desired acceleration, NED (m/s^2).
            velocity_ned: ``(n, 3)`` current air-relative velocity, NED (m/s; the ground velocity less the
                wind, the ground velocity itself in still air); gives V, chi, gamma.
            drag_n: ``(n,)`` current drag (N, positive).
            mass_kg: ``(n,)`` current mass (kg).
            max_load_factor: optional ``(n,)`` per-agent ceiling, combined with the limits' one
                (the smaller wins; never below the minimum load factor).
            max_thrust_n: optional ``(n,)`` per-agent thrust ceiling (N), e.g. the full-throttle
                envelope at the current airspeed (:func:`cosim.flight.aircraft.full_throttle_thrust`);
                the smaller of it and ``limits.max_thrust_n`` applies.
            min_speed_mps, max_speed_mps: optional ``(n,)`` speed envelope (m/s).
            alpha_rad: optional ``(n,)`` angle of attack (rad): the thrust then acts along the body
                axis, ``T cos(alpha)`` along the velocity and ``T sin(alpha)`` with the lift (the
                returned ``lift_n`` is the aerodynamic part). ``None``: thrust along the velocity,
                the paper's model.
            track_velocity_ned: optional ``(n, 3)`` ground velocity (m/s, NED) in wind: the feasible box of
                step 0 is then taken along and across the ground track (module docstring); None: along
                ``velocity_ned``.

        Returns:
            :class:`GuidanceCommand` with ``(n,)`` arrays; ``bank_rad`` is the wind-axis bank mu
            (positive: right wing down, turning right).
        """
        lim = self.limits
        g = lim.g_mps2
        v = np.asarray(velocity_ned, dtype=float)
        mass = np.asarray(mass_kg, dtype=float)
        drag = np.asarray(drag_n, dtype=float)
        t_max = lim.max_thrust_n if max_thrust_n is None else np.minimum(max_thrust_n, lim.max_thrust_n)
        u_asked = np.asarray(u, dtype=float)
        box_v = v if track_velocity_ned is None else np.asarray(track_velocity_ned, dtype=float)
        u, along_clip, sat_cross, sat_vertical = self._feasible(u_asked, box_v, drag, mass, t_max, max_load_factor)
        sat_along = along_clip != 0
        # Path-frame components straight from the velocity (no trigonometry: this runs every FDM step):
        # cos(gamma) = h / V, sin(gamma) = -v_d / V, cos(chi) = v_n / h, sin(chi) = v_e / h.
        vn, ve, vd = v[:, 0], v[:, 1], v[:, 2]
        un, ue, ud = u[:, 0], u[:, 1], u[:, 2]
        h = np.maximum(np.hypot(vn, ve), 1e-9)
        speed = np.sqrt(h * h + vd * vd)
        cos_g, sin_g = h / speed, -vd / speed
        horiz = (vn * un + ve * ue) / h  # u along the horizontal track direction
        a_t = cos_g * horiz - sin_g * ud
        a_chi = (vn * ue - ve * un) / h
        a_gam = -sin_g * horiz - cos_g * ud

        # 1. speed envelope on the along-track acceleration.
        sat_speed = np.zeros(u.shape[0], dtype=bool)
        if min_speed_mps is not None:
            floor = (np.asarray(min_speed_mps) - speed) / lim.speed_time_constant_s
            sat_speed |= a_t < floor
            a_t = np.maximum(a_t, floor)
        if max_speed_mps is not None:
            ceil = (np.asarray(max_speed_mps) - speed) / lim.speed_time_constant_s
            sat_speed |= a_t > ceil
            a_t = np.minimum(a_t, ceil)

        # 2. thrust from the along-track balance (T cos(alpha) along the velocity when alpha is given).
        cos_a = 1.0 if alpha_rad is None else np.cos(alpha_rad)
        demand = (mass * (a_t + g * sin_g) + drag) / cos_a
        # what the law asked for, before any limit (recorded as demand_thrust_n)
        a_t_asked = cos_g * (vn * u_asked[:, 0] + ve * u_asked[:, 1]) / h - sin_g * u_asked[:, 2]
        demand_asked = (mass * (a_t_asked + g * sin_g) + drag) / cos_a
        sat_thrust = (sat_along | (demand_asked < lim.min_thrust_n) | (demand_asked > t_max)
                      | (demand < lim.min_thrust_n) | (demand > t_max))
        # a ceiling below the floor (e.g. a propeller that windmills at full throttle) leaves the floor
        thrust = np.maximum(np.minimum(demand, t_max), lim.min_thrust_n)
        # an along-heading demand beyond the box is a thrust limit: full thrust, or none (unless the
        # speed envelope overrode the law's demand)
        thrust = np.where((along_clip > 0) & ~sat_speed, np.maximum(t_max, lim.min_thrust_n),
                          np.where((along_clip < 0) & ~sat_speed, lim.min_thrust_n, thrust))
        # the thrust's normal component T sin(alpha) lifts too: the wing supplies the rest
        thrust_normal = 0.0 if alpha_rad is None else thrust * np.sin(alpha_rad)

        # 3. normal plane -> (mu, normal force F); the bank limit keeps the vertical part of F.
        vertical = a_gam + g * cos_g  # required F cos(mu) / m
        # Below the load-factor floor the lift cannot follow anyway; flooring the vertical part before
        # the bank is computed keeps mu from flipping sign (or passing 90 deg) in a push-over.
        low = vertical < lim.min_load_factor * g
        vertical = np.maximum(vertical, lim.min_load_factor * g)
        mu = np.arctan2(a_chi, vertical)
        force = mass * np.hypot(a_chi, vertical)
        mu_max = lim.max_bank_rad
        sat_bank = np.abs(mu) > mu_max
        if sat_bank.any():
            mu_c = np.minimum(np.maximum(mu, -mu_max), mu_max)
            force = np.where(sat_bank, mass * vertical / np.cos(mu_c), force)
            mu = mu_c

        # 4. load factor of the aerodynamic lift L = F - T sin(alpha).
        lift = force - thrust_normal
        n_max = lim.max_load_factor
        if max_load_factor is not None:
            n_max = np.maximum(np.minimum(max_load_factor, n_max), lim.min_load_factor)
        w = mass * g
        lo, hi = lim.min_load_factor * w, n_max * w
        sat_load = sat_vertical | low | (lift < lo) | (lift > hi)
        lift = np.minimum(np.maximum(lift, lo), hi)
        accel = (thrust * cos_a - drag) / mass - g * sin_g
        return GuidanceCommand(mu, lift, thrust, sat_bank | sat_cross, sat_load, sat_thrust, sat_speed, demand_asked,
                               accel)

    def _feasible(
        self,
        u: np.ndarray,
        v: np.ndarray,
        drag: np.ndarray,
        mass: np.ndarray,
        t_max: float | np.ndarray,
        max_load_factor: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step 0 of the limits: ``u`` clipped to the level-flight feasible box of each agent.

        Returns the clipped ``(n, 3)`` acceleration, the ``(n,)`` sign of the along-heading clip (+1: the
        law asked for more than full thrust gives, -1: more braking than drag gives, 0: none) and the
        ``(n,)`` flags of the cross-heading and vertical clips.
        """
        lim = self.limits
        g = lim.g_mps2
        n_max = lim.max_load_factor if max_load_factor is None else np.minimum(max_load_factor, lim.max_load_factor)
        # a ceiling below the floor (a windmilling propeller) leaves the coasting deceleration
        along_lo = (lim.min_thrust_n - drag) / mass
        along_hi = np.maximum((t_max - drag) / mass, along_lo)
        up_hi = np.maximum((n_max - 1.0) * g, 0.0)
        clipped, along_excess, sat_cross, sat_up = clip_level_box(
            u, v, along_lo, along_hi, g * np.tan(lim.max_bank_rad), -(1.0 - lim.min_load_factor) * g, up_hi)
        return clipped, np.sign(along_excess), sat_cross, sat_up


def clip_level_box(u: np.ndarray, track: np.ndarray, along_lo, along_hi, cross_max, up_lo, up_hi
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step 0's geometry: ``u`` ``(n, 3)`` (NED, m/s^2) clipped to a box in the level frame of the heading of
    ``track`` ``(n, 3)``: along the heading within [along_lo, along_hi], across it within +-cross_max, up within
    [up_lo, up_hi] (scalars or ``(n,)``). Shared by guidance and the point-mass model
    (:func:`cosim.pointmass.clip_level`).

    Returns the clipped ``(n, 3)`` acceleration, the ``(n,)`` along-heading excess (asked minus kept: > 0 beyond
    the top of the box, < 0 below it) and the ``(n,)`` flags of the cross-heading and vertical clips.
    """
    h = np.maximum(np.hypot(track[:, 0], track[:, 1]), 1e-9)
    cos_c, sin_c = track[:, 0] / h, track[:, 1] / h
    along = cos_c * u[:, 0] + sin_c * u[:, 1]
    cross = -sin_c * u[:, 0] + cos_c * u[:, 1]
    up = -u[:, 2]
    along_c = np.minimum(np.maximum(along, along_lo), along_hi)
    cross_c = np.minimum(np.maximum(cross, -cross_max), cross_max)  # np.clip's values, a third of its cost
    up_c = np.minimum(np.maximum(up, up_lo), up_hi)
    clipped = np.empty_like(u)
    clipped[:, 0] = cos_c * along_c - sin_c * cross_c
    clipped[:, 1] = sin_c * along_c + cos_c * cross_c
    clipped[:, 2] = -up_c
    return clipped, along - along_c, cross_c != cross, up_c != up
