"""Write the Aerosonde's inner-loop autopilot as a JSBSim system (``Systems/aerosonde_autopilot.xml``).

Run ``python aircraft/aerosonde/generate_autopilot.py`` (``generate_model.py`` runs it too). The loops are
the ones of the project's Python reference autopilot (``cosim/flight/autopilot.py``: same structure, same
gains, the same conditional-integration anti-windup and integrator limits, operation for operation), except
the speed loop, which closes on a filtered airspeed rate instead of the FDM's propeller thrust:

* bank (wind-axis mu) -> aileron, PI + roll-rate damping + steady-turn feedforward;
* normal force -> elevator, PI on the CL error + pitch-rate damping + static Cm = 0 feedforward; the
  measured normal force is the accelerometers' m g0 (Nz cos(alpha) + Nx sin(alpha)) = L + T sin(alpha);
* sideslip -> rudder, PI + yaw damper on r - r_turn + adverse-yaw feedforward;
* airspeed rate -> throttle: a throttle feedforward (from the measured thrust map, written by the caller)
  plus a PI on the airspeed-rate error; the integral of that error is a speed error, so the loop holds the
  speed profile the commanded rate integrates to. The airspeed rate is a complementary filter's: the
  accelerometers' specific force along the air path less g sin(gamma_air) above its crossover
  (``ap/cfg/airspeed-filter-radps``, 1 rad/s), the pitot's airspeed below it; gusts and pitot noise reach it
  scaled by the crossover instead of divided by the frame.

Interface (all properties, SI units and radians):

* ``ap/engaged`` (0/1): the channels run only when 1 (the ``execute`` attribute): trim runs with the
  autopilot off, and the surfaces are then commanded through ``fcs/*-cmd-norm`` as before;
* targets, written by the caller at the control rate: ``ap/target/bank-rad``, ``ap/target/normal-force-n``,
  ``ap/target/airspeed-rate-mps2``, ``ap/target/throttle-ff-norm``, ``ap/target/full-throttle`` (0/1);
* configuration, written once at engagement: ``ap/cfg/*`` (trim surfaces, elevator offset, design dynamic
  pressure, wing area) and the gains ``ap/gain/<AutopilotParams field>``; integrator states ``ap/state/*``;
* measurements: the ``ap/in/*`` layer. Every loop reads the aircraft only through it (airspeed, dynamic
  pressure, attitude, air-flow angles, body rates, specific force, mass); each entry is a unit gain on an
  FDM property, then, while ``ap/sensors/enabled`` is 1, the ``AP sensors`` channel degrades it (noise from a
  JSBSim ``<sensor>``, a bias, a pitot lag for the airspeed: ``sensor_channel``, configured per flight by
  ``cosim.flight.sensors``), without touching the loops;
* outputs: ``fcs/aileron-cmd-norm``, ``fcs/elevator-cmd-norm``, ``fcs/rudder-cmd-norm``,
  ``fcs/throttle-cmd-norm`` (the flight control system's inputs) and ``ap/stop/<surface>`` (1 when that
  command sits at a stop).
"""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent
G0 = 9.80665  # m/s^2 (JSBSim's standard gravity, the unit of accelerations/N*)
FT = 0.3048
PSF_PA = 47.88025898033584  # Pa per lbf/ft^2

#: Default gains and limits: the values of ``cosim.flight.autopilot.AutopilotParams`` (a test checks that
#: they agree); the caller overwrites them at engagement.
GAINS = {
    "kp_mu": 6.0, "ki_mu": 1.0, "kd_p": 0.4,
    "k_ff_cl": -1.0, "kp_cl": 0.4, "ki_cl": 2.0, "kd_q": 0.6,
    "k_beta": 12.0, "ki_beta": 10.0, "k_r": 0.5, "k_ari": -0.16, "k_pr": -0.17,
    "k_ail_r": -4.88, "k_rud_r": -4.57,
    "kp_vdot": 0.033, "ki_vdot": 0.165,
    "max_bank_rad": 0.6108652381980153, "max_cl_cmd": 1.1, "min_cl_cmd": -0.3, "integrator_limit": 0.5,
}
CFG = {"aileron-trim-norm": 0.0, "rudder-trim-norm": 0.0, "elevator-offset-norm": 0.0,
       "design-qbar-pa": 238.0, "wing-area-m2": 0.55, "mass-kg": 11.0,
       # the airspeed-rate filter's crossover (rad/s): turbulence and pitot noise reach the rate scaled by it
       "airspeed-filter-radps": 1.0}
TARGETS = {"bank-rad": 0.0, "normal-force-n": 0.0, "airspeed-rate-mps2": 0.0, "throttle-ff-norm": 0.0,
           "full-throttle": 0.0}
STATES = ("i-mu", "i-cl", "i-beta", "i-vdot", "airspeed-est-mps")


def fx(e) -> str:
    """A JSBSim function body from a nested tuple: ``("sum", "a/b", 2.0)`` -> ``<sum><property>...``.

    Strings are property names, numbers are values, tuples are ``(operation, *arguments)``.
    """
    if isinstance(e, bool):
        raise TypeError("use 0/1, not booleans")
    if isinstance(e, int | float):
        return f"<value>{float(e)!r}</value>"
    if isinstance(e, str):
        return f"<property>{e}</property>"
    op, *args = e
    return f"<{op}>" + "".join(fx(a) for a in args) + f"</{op}>"


def function(name: str, expr, clip: tuple | None = None, output: str | tuple[str, ...] | None = None,
             note: str = "") -> str:
    """An ``fcs_function`` component computing ``expr`` (see :func:`fx`), optionally clipped, written to
    ``output`` (one property or several)."""
    lines = [f'    <fcs_function name="{name}">']
    if note:
        lines.append(f"      <!-- {note} -->")
    lines.append(f"      <function>{fx(expr)}</function>")
    if clip is not None:
        lo, hi = (fx(c).replace("<value>", "").replace("</value>", "").replace("<property>", "")
                  .replace("</property>", "") for c in clip)
        lines.append(f"      <clipto><min>{lo}</min><max>{hi}</max></clipto>")
    for out in (output,) if isinstance(output, str) else output or ():
        lines.append(f"      <output>{out}</output>")
    lines.append("    </fcs_function>")
    return "\n".join(lines)


def sensor(name: str, source: str, gain: float = 1.0) -> str:
    return (f'    <pure_gain name="ap/in/{name}"><input>{source}</input><gain>{gain!r}</gain></pure_gain>')


def g(name: str) -> str:
    return f"ap/gain/{name}"


def neg(e):
    return ("product", -1.0, e)


def between(x, lo, hi):
    """1 when lo < x < hi."""
    return ("and", ("lt", lo, x), ("lt", x, hi))


def integrator(name: str, grow_when, increment, note: str) -> str:
    """Conditional integration (the Python autopilot's anti-windup): integrate ``increment`` (already times
    dt) while ``grow_when`` is 1, hold otherwise; the state is clipped to +-integrator_limit. Declared after
    the output it feeds, so that output used the previous frame's state, as the Python code does."""
    state = f"ap/state/{name}"
    lim = g("integrator_limit")
    expr = ("ifthen", grow_when, ("sum", state, increment), state)
    return function(state, ("max", neg(lim), ("min", lim, expr)), note=note)


def channels() -> list[tuple[str, list[str]]]:
    """The components, channel by channel. Each component costs about 200 machine instructions per frame
    and each function operation about 40 (measured with callgrind; a bare Aerosonde frame is about 44k), so
    the loops are written with few components: intermediate values get their own component only where two
    consumers share them."""
    dt = "simulation/dt"
    v, qbar, s = "ap/in/airspeed-mps", "ap/in/qbar-pa", "ap/gain-schedule"
    a, b, phi, th = "ap/in/alpha-rad", "ap/in/beta-rad", "ap/in/phi-rad", "ap/in/theta-rad"
    mu, r_turn = "ap/bank-rad", "ap/r-turn-radps"
    v1 = ("max", v, 1.0)  # the Python autopilot's max(V, 1)
    inputs = [
        sensor("airspeed-mps", "velocities/vt-fps", FT),
        sensor("qbar-pa", "aero/qbar-psf", PSF_PA),
        sensor("phi-rad", "attitude/phi-rad"),
        sensor("theta-rad", "attitude/theta-rad"),
        sensor("alpha-rad", "aero/alpha-rad"),
        sensor("beta-rad", "aero/beta-rad"),
        sensor("p-radps", "velocities/p-rad_sec"),
        sensor("q-radps", "velocities/q-rad_sec"),
        sensor("r-radps", "velocities/r-rad_sec"),
        sensor("nx", "accelerations/Nx"),
        sensor("nz", "accelerations/Nz"),
    ]
    common = [
        function(s, ("sqrt", ("quotient", "ap/cfg/design-qbar-pa", ("max", qbar, 0.1))), clip=(0.3, 3.0),
                 note="surface gains scale with sqrt(qbar_design / qbar)"),
        # wind-axis bank from the air-flow angles and the Euler angles (independent of heading):
        # sin(mu) cos(gamma) = st ca sb + sf ct cb - sa sb cf ct,  cos(mu) cos(gamma) = st sa + ca cf ct
        function(mu, ("atan2",
                      ("sum", ("product", ("sin", th), ("cos", a), ("sin", b)),
                       ("product", ("sin", phi), ("cos", th), ("cos", b)),
                       ("product", -1.0, ("sin", a), ("sin", b), ("cos", phi), ("cos", th))),
                      ("sum", ("product", ("sin", th), ("sin", a)),
                       ("product", ("cos", a), ("cos", phi), ("cos", th)))),
                 note="wind-axis bank mu (rad), right wing down positive"),
        function(r_turn, ("quotient", ("product", G0, ("sin", mu), ("cos", th)), v1),
                 note="yaw rate of a coordinated turn at the current bank (rad/s)"),
        function("ap/sin-gamma-air", ("difference", ("product", ("cos", a), ("cos", b), ("sin", th)),
                                      ("product", ("cos", th), ("sum", ("product", ("sin", b), ("sin", phi)),
                                                                 ("product", ("sin", a), ("cos", b),
                                                                  ("cos", phi))))),
                 note="sine of the air-relative flight path angle"),
        function("ap/normal-force-n", ("product", "ap/cfg/mass-kg", G0,
                                       ("sum", ("product", "ap/in/nz", ("cos", a)),
                                        ("product", "ap/in/nx", ("sin", a)))),
                 note="accelerometers: L + T sin(alpha) (N)"),
        # the airspeed rate of a complementary filter (as TECS's): the accelerometers' rate along the air path
        # above the crossover, the pitot's below it. Differenced over one 480 Hz frame, the pitot's airspeed
        # carried the turbulence's every step: 13 m/s^2 (std) of rate in moderate turbulence, which drove the
        # throttle from stop to stop and left the realised thrust 20 N below guidance's (paper_wind).
        function("ap/airspeed-rate-mps2", ("sum", ("product", G0, ("cos", b), ("difference",
                                                    ("product", "ap/in/nx", ("cos", a)),
                                                    ("product", "ap/in/nz", ("sin", a)))),
                                           ("product", -G0, "ap/sin-gamma-air"),
                                           ("product", "ap/cfg/airspeed-filter-radps",
                                            ("difference", v, "ap/state/airspeed-est-mps"))),
                 note="airspeed rate (m/s^2): specific force along the air path less g sin(gamma), "
                      "plus the crossover times the pitot's correction"),
        function("ap/state/airspeed-est-mps", ("sum", "ap/state/airspeed-est-mps",
                                               ("product", "ap/airspeed-rate-mps2", dt)),
                 note="the filter's airspeed (m/s)"),
    ]
    e_mu, ail_u = "ap/roll/error-rad", "ap/roll/aileron-unclipped"
    mb = g("max_bank_rad")
    roll = [
        function(e_mu, ("difference", ("max", neg(mb), ("min", mb, "ap/target/bank-rad")), mu)),
        # unclipped: the yaw loop's adverse-yaw feedforward uses it, as the Python reference does
        function(ail_u, ("sum", "ap/cfg/aileron-trim-norm", ("quotient", ("product", g("k_ail_r"), r_turn), v1),
                         ("product", s, ("sum", ("product", g("kp_mu"), e_mu),
                                         ("product", -1.0, g("kd_p"), "ap/in/p-radps"), "ap/state/i-mu")))),
        integrator("i-mu", ("or", between(ail_u, -1.0, 1.0), ("nq", ("ge", ail_u, 1.0), ("gt", e_mu, 0.0))),
                   ("product", g("ki_mu"), e_mu, dt), "bank integrator"),
        function("ap/roll/aileron-norm", ail_u, clip=(-1.0, 1.0), output="fcs/aileron-cmd-norm"),
    ]
    cl_c, e_cl, ele = "ap/pitch/cl-cmd", "ap/pitch/cl-error", "ap/pitch/elevator-norm"
    qs = ("product", ("max", qbar, 0.1), "ap/cfg/wing-area-m2")
    pitch = [
        function(cl_c, ("quotient", "ap/target/normal-force-n", qs), clip=(g("min_cl_cmd"), g("max_cl_cmd")),
                 note="stall protection on the commanded lift coefficient"),
        function(e_cl, ("difference", cl_c, ("quotient", "ap/normal-force-n", qs))),
        function(ele, ("difference",
                       ("sum", "ap/cfg/elevator-offset-norm", ("product", g("k_ff_cl"), cl_c),
                        ("product", s, ("sum", ("product", -1.0, g("kp_cl"), e_cl),
                                        ("product", g("kd_q"), "ap/in/q-radps")))),
                       "ap/state/i-cl"),
                 clip=(-1.0, 1.0), output="fcs/elevator-cmd-norm", note="nose-up = negative elevator"),
        integrator("i-cl", ("or", between(ele, -1.0, 1.0), ("nq", ("le", ele, -1.0), ("gt", e_cl, 0.0))),
                   ("product", g("ki_cl"), e_cl, dt, s), "lift integrator"),
    ]
    rud = "ap/yaw/rudder-norm"
    yaw = [
        function(rud, ("sum", "ap/cfg/rudder-trim-norm", ("quotient", ("product", g("k_rud_r"), r_turn), v1),
                       ("product", s, ("sum",
                                       ("product", -1.0, g("k_beta"), b),
                                       ("product", g("k_r"), ("difference", "ap/in/r-radps", r_turn)),
                                       ("product", -1.0, "ap/state/i-beta"),
                                       ("product", g("k_ari"), ("difference", ail_u, "ap/cfg/aileron-trim-norm")),
                                       ("product", g("k_pr"), "ap/in/p-radps")))),
                 clip=(-1.0, 1.0), output="fcs/rudder-cmd-norm",
                 note="beta > 0 needs nose-right yaw, i.e. negative rudder"),
        integrator("i-beta", ("or", between(rud, -1.0, 1.0), ("nq", ("ge", rud, 1.0), ("lt", b, 0.0))),
                   ("product", g("ki_beta"), b, dt), "sideslip integrator"),
    ]
    e_v, thr = "ap/speed/airspeed-rate-error-mps2", "ap/speed/throttle-norm"
    speed = [
        function(e_v, ("difference", "ap/target/airspeed-rate-mps2", "ap/airspeed-rate-mps2")),
        function(thr, ("ifthen", ("eq", "ap/target/full-throttle", 1.0), 1.0,
                       ("sum", "ap/target/throttle-ff-norm", ("product", g("kp_vdot"), e_v), "ap/state/i-vdot")),
                 clip=(0.0, 1.0), output="fcs/throttle-cmd-norm",
                 note="a demand beyond the thrust envelope is a full-throttle command"),
        integrator("i-vdot", ("or", between(thr, 0.0, 1.0), ("nq", ("ge", thr, 1.0), ("gt", e_v, 0.0))),
                   ("product", g("ki_vdot"), e_v, dt), "airspeed-rate integrator (a speed error)"),
    ]
    return [("AP inputs", inputs), ("AP common", common), ("AP roll", roll), ("AP pitch", pitch),
            ("AP yaw", yaw), ("AP speed", speed)]


#: The measurement layer's sensed quantities by sensor group (``[sensors.<group>]`` of a scenario); the
#: dynamic pressure follows the measured airspeed (a pitot-static system measures qbar, the airspeed derives
#: from it).
SENSOR_GROUPS = {
    "airspeed": ("airspeed-mps",),
    "attitude": ("phi-rad", "theta-rad"),
    "rates": ("p-radps", "q-radps", "r-radps"),
    "flow_angles": ("alpha-rad", "beta-rad"),
    "accelerometers": ("nx", "nz"),
}


def sensor_channel() -> list[str]:
    """``AP sensors``: runs after ``AP inputs`` while ``ap/sensors/enabled`` is 1 and replaces each ``ap/in/x``
    by ``x + bias + sigma n`` (n a standard normal drawn every frame by a JSBSim ``<sensor>`` whose own seed is
    ``ap/noise/x/randomseed``; sigma ``ap/sensor/x/noise-std`` and the bias ``ap/sensor/x/bias`` are written
    once per flight), the airspeed then through a first-order lag, exact for an input held over the step:
    ``y += c (x - y)`` with ``ap/sensor/airspeed-mps/lag-gain`` c = 1 - exp(-dt / tau) (0: none). FGSensor's own
    noise, bias and lag are fixed when the XML is read; scaling a unit-noise sensor by properties lets one model
    file serve every scenario, and a perfect sensor (sigma = bias = 0) gives the true value exactly. The lag is
    not a ``lag_filter``: JSBSim 1.3's filter starts from 0 instead of its first input (its initialisation
    copies the input member before reading it), and its state cannot be set; this one starts where the caller
    sets ``ap/sensor/airspeed-mps-measured``."""
    comps = []
    for group, names in SENSOR_GROUPS.items():
        for x in names:
            base = f"ap/sensor/{x}"
            comps.append(f'    <sensor name="ap/noise/{x}"><input>ap/zero</input>'
                         f'<noise variation="ABSOLUTE" distribution="GAUSSIAN">1.0</noise></sensor>')
            raw = ("sum", f"ap/in/{x}", f"{base}/bias", ("product", f"{base}/noise-std", f"ap/noise/{x}"))
            if group != "airspeed":
                comps.append(function(f"{base}-measured", raw, output=f"ap/in/{x}"))
                continue
            c, y, true = f"{base}/lag-gain", f"{base}-measured", f"{base}-true"
            lagged = ("sum", y, ("product", c, ("difference", f"{base}-raw", y)))
            comps += [function(true, f"ap/in/{x}", note="the true airspeed, before this layer replaces it"),
                      function(f"{base}-raw", raw),
                      function(y, ("ifthen", ("gt", c, 0.0), lagged, f"{base}-raw"),
                               output=f"ap/in/{x}", note="pitot-static lag: y += c (x - y), c = 1 - exp(-dt / tau)"),
                      function("ap/sensor/qbar-pa-measured",
                               ("product", "ap/in/qbar-pa",
                                ("pow", ("quotient", f"ap/in/{x}", ("max", true, 1.0)), 2.0)),
                               output="ap/in/qbar-pa", note="qbar consistent with the measured airspeed")]
    return comps


def sensor_properties() -> list[str]:
    """Declarations of the sensor layer's configuration (perfect sensors until written)."""
    decl = ['  <property value="0">ap/sensors/enabled</property>', '  <property value="0.0">ap/zero</property>']
    for names in SENSOR_GROUPS.values():
        for x in names:
            decl += [f'  <property value="0.0">ap/sensor/{x}/{k}</property>' for k in ("noise-std", "bias")]
    decl.append('  <property value="0.0">ap/sensor/airspeed-mps/lag-gain</property>')
    return decl


def autopilot_xml() -> str:
    decl = ['  <property value="0">ap/engaged</property>']
    decl += [f'  <property value="{v!r}">ap/gain/{k}</property>' for k, v in GAINS.items()]
    decl += [f'  <property value="{v!r}">ap/cfg/{k}</property>' for k, v in CFG.items()]
    decl += [f'  <property value="{v!r}">ap/target/{k}</property>' for k, v in TARGETS.items()]
    decl += [f'  <property value="0.0">ap/state/{k}</property>' for k in STATES]
    chans = channels()
    blocks = [f'  <channel name="{name}" execute="ap/engaged">\n' + "\n".join(comps) + "\n  </channel>"
              for name, comps in chans]
    blocks.insert(1, '  <channel name="AP sensors" execute="ap/sensors/enabled">\n' + "\n".join(sensor_channel())
                  + "\n  </channel>")
    body = "\n".join(blocks)
    decl += sensor_properties()
    doc = __doc__.split("\n\n", 1)[1].replace("``", "").replace("--", "-")
    return f"""<?xml version="1.0"?>
<!-- GENERATED by aircraft/aerosonde/generate_autopilot.py: edit that script, not this file.

{doc}-->
<system name="aerosonde-autopilot">
{chr(10).join(decl)}
{body}
</system>
"""


def main() -> None:
    (HERE / "Systems").mkdir(exist_ok=True)
    (HERE / "Systems" / "aerosonde_autopilot.xml").write_text(autopilot_xml())


if __name__ == "__main__":
    main()
