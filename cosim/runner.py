"""One path from a scenario to a judged run, shared by ``cosim.api.run`` and the sweeps (:mod:`cosim.campaign`).

Steps (each a function, so that a sweep can make its certificates once per loop and its runs in workers):

1. :func:`aircraft_model` -- for a JSBSim run, the point-mass model of the aircraft from its identification at
   the scenario's reference condition (cached on disk; :mod:`cosim.flight.identify`). A failure costs the
   point-mass model and the aircraft's certificate only.
2. :func:`certificate` -- the certificate of the loop flown, of the reference run's loop, and with the
   identified lags of the aircraft's loop (:func:`cosim.stability.certify_scenario`); a failure is recorded.
3. :func:`fly_models` -- the ideal reference alone, or JSBSim with its reference and point-mass runs from the
   same initial state and delay realisation.
4. :func:`judge` -- the metrics (:mod:`cosim.metrics`) and the monitors' verdict (:func:`cosim.monitors.judge_run`)
   with the pre-flight warnings (:func:`preflight_events`) and the fault timeline.
"""

from __future__ import annotations

from typing import Any

from cosim.outcomes import Event
from cosim.results import RunResult


def aircraft_model(scenario) -> tuple[Any, str | None]:
    """``(PointMassModel, None)``, or ``(None, why)`` when the identification failed; ``(None, None)`` for a
    reference-only scenario."""
    if scenario.model != "both":
        return None, None
    from cosim.pointmass import model_for

    try:
        return model_for(scenario), None
    except Exception as exc:  # the identification failed: the other models still fly
        return None, f"{type(exc).__name__}: {exc}"


def certificate(scenario, model=None) -> dict[str, Any]:
    """The scenario's certificate (see :func:`cosim.stability.certify_scenario`); with the aircraft's
    point-mass ``model`` (:func:`aircraft_model`) also the aircraft's loop (its lags) and the region of
    attraction under its acceleration envelope. A solver or numerics failure is returned as
    ``{"error": ...}``, it does not cost the run."""
    from cosim.stability import certify_scenario

    lags = None if model is None else model.lags
    envelope = None if model is None else model.envelope
    couplings = () if model is None else model.couplings
    try:
        return certify_scenario(scenario, lags=lags, envelope=envelope, couplings=couplings)
    except Exception as exc:  # any failure of the certificate is reported, not raised
        return {"error": f"{type(exc).__name__}: {exc}"}


def preflight_events(scenario, cert: dict[str, Any] | None) -> list[Event]:
    """Warnings before anything flies: the aircraft's loop (identified lags, the network, the law's hold)
    is certified by no criterion, or its exact constant-delay margin is below the scenario's delay bound; the
    initial state lies outside the certified region of attraction under saturation (or none is certified); the
    run is too short for the divergence tests; its turbulence brings updrafts that outrun the brakes."""
    events = region_events(cert) + short_run_events(scenario) + updraft_events(scenario)
    craft = (cert or {}).get("aircraft")
    if not craft:
        if scenario.model == "both" and cert and "error" not in cert:  # no lags: the identification failed
            events.append(Event("preflight", "aircraft", 0.0, "warning", (), (
                "the aircraft's loop has no certificate and no region of attraction: its identification failed "
                "(the point-mass model's outcome says why)")))
        return events
    d = 0.0 if scenario.delay.kind == "none" else scenario.delay.max_delay_s
    # the margin of the law as flown, sampled and held, where it is computed (at 20 Hz it is 0.1 s below the
    # continuous-time one on lowgain_k3: cosim.stability.sampled), else the continuous-time law's
    margin, held = _margin(craft)
    own, _ = _margin(cert)
    if craft.get("exact_margin") is None and own is not None and own < d:
        # no margin of the aircraft's loop (velocity_predict with lags): the loop's own margin, without the
        # lags, is then the best warning there is, and one that JSON's null must not read as "infinite"
        events.append(Event("preflight", "aircraft", 0.0, "warning", (), (
            f"the loop loses stability at a constant delay of {own:.3g} s (its own characteristic equation, "
            f"without the aircraft's lags, whose margin is not computed for this law), below the scenario's delay "
            f"bound {d:g} s"), figures={"exact_margin_s": own, "delay_bound_s": d}))
    if margin is not None and margin < d:
        ideal = cert.get("exact_margin_s")
        how = " with the law held at the control rate" if held else ""
        ideal_text = "infinite" if ideal is None else format(ideal, ".3g") + " s"
        events.append(Event("preflight", "aircraft", 0.0, "warning", (), (
            f"the aircraft's loop{how} loses stability at a constant delay of {margin:.3g} s, below the scenario's "
            f"delay bound {d:g} s (the ideal loop's margin: {ideal_text})"),
            figures={"aircraft_margin_s": margin, "delay_bound_s": d}))
    coupled, coupled_held = _coupled_margin(craft)
    if coupled is not None and coupled < d and (margin is None or coupled < margin):
        how = "with the law held at the control rate (the loop as flown)" if coupled_held else "(continuous-time law)"
        events.append(Event("preflight", "aircraft", 0.0, "warning", (), (
            f"with the identified couplings between its axes the aircraft's loop {how} loses stability at a "
            f"constant delay of {coupled:.3g} s, below the scenario's delay bound {d:g} s (the axes alone: "
            f"{'infinite' if margin is None else format(margin, '.3g') + ' s'}; cosim.stability.coupled, "
            f"cosim.stability.sampled)"), figures={"aircraft_margin_coupled_s": coupled, "delay_bound_s": d}))
    if not craft.get("certified_by"):
        why = (f" ({craft['refuted_by_couplings']}; the axes alone: certified by "
               f"{', '.join(craft.get('certified_by_axes_alone') or [])})" if craft.get("refuted_by_couplings") else "")
        events.append(Event("preflight", "aircraft", 0.0, "warning", (),
                            "no criterion certifies the aircraft's loop (identified lags, network, the law's hold) "
                            f"at d = {d:g} s{why}: see the certificate's aircraft block"))
    return events


def _margin(block: dict[str, Any]) -> tuple[float | None, bool]:
    """(margin in s or None = infinite, whether it is the sampled one) of a certificate block: the sampled one
    unless it is only a lower bound (a scan the size limit or the time budget stopped), then the continuous-time
    law's (a loss of stability below the delay bound is then never one that was not found)."""
    return _held_or_continuous(block.get("exact_margin_sampled"), block.get("exact_margin_s"))


def _coupled_margin(craft: dict[str, Any]) -> tuple[float | None, bool]:
    """:func:`_margin` of the aircraft block's margins with the couplings between the axes (None also where
    neither is computed)."""
    return _held_or_continuous(craft.get("exact_margin_coupled_sampled"),
                               (craft.get("exact_margin_coupled") or {}).get("value_s"))


def _held_or_continuous(held: dict[str, Any] | None, continuous_s: float | None) -> tuple[float | None, bool]:
    """(the held law's margin, True) unless it is missing or only a lower bound, else (``continuous_s``, False)."""
    if held and not held.get("lower_bound"):
        return held.get("value_s"), True
    return continuous_s, False


def short_run_events(scenario) -> list[Event]:
    """Warnings when ``duration_s`` is too short for the monitors' divergence tests
    (:func:`cosim.monitors.shortest_divergence_run_s`: a diverging fleet would then end ``not_converged``) or for
    the tests of the run's end (:func:`cosim.monitors.end_tests_apply`: sustained saturation and oscillation are
    then not judged)."""
    from cosim.monitors import end_tests_apply, shortest_divergence_run_s

    cfg = scenario.monitors
    fast, slow = shortest_divergence_run_s(cfg)
    t = float(scenario.duration_s)
    events = []
    if t < slow:
        which = ("neither test can fire, so a diverging fleet ends 'not converged'" if t < fast else
                 "only an error that doubles every window is caught; a fleet diverging more slowly ends "
                 "'not converged'")
        events.append(Event("preflight", "monitors", 0.0, "warning", (), (
            f"the run ({t:g} s) is too short for the divergence tests ({fast:g} s for an error doubling every "
            f"window, {slow:g} s for a steady growth; monitors.divergence_window_s = {cfg.divergence_window_s:g} s):"
            f" {which}; fly longer or shorten the window")))
    if scenario.model != "reference" and not end_tests_apply(scenario):
        events.append(Event("preflight", "monitors", 0.0, "warning", (), (
            f"the run ({t:g} s) is too short for the tests of its end: sustained saturation and oscillation are "
            f"judged over the final window (monitors.final_window_s = {cfg.final_window_s:g} s), which must lie in "
            f"the second half of the run, after the acquisition; they are not judged; fly at least "
            f"{2 * cfg.final_window_s:g} s or shorten the window")))
    return events


def updraft_events(scenario) -> list[Event]:
    """A warning when the updraft the run's turbulence brings with even odds (:func:`cosim.flight.environment.
    run_updraft`) gives a UAV holding its height more along-track acceleration than its drag takes away at zero
    thrust (the level-flight braking limit at the reference's airspeed, :func:`cosim.flight.envelope.
    along_track_range`): the formation cannot be held through it, and the point masses, which fly no
    turbulence, will not show it."""
    from cosim.flight.environment import run_updraft

    if scenario.model == "reference":
        return []
    up = run_updraft(scenario)
    if up is None:
        return []
    from cosim.coordinator import PROJECT_ROOT
    from cosim.errors import FlightSetupError, InputError
    from cosim.flight.envelope import along_track_range

    try:
        braking = -along_track_range(scenario.agents.aircraft, PROJECT_ROOT, up["height_m"], up["airspeed_mps"])[0]
    except (FlightSetupError, InputError):  # an untrimmable reference speed is refused elsewhere, its field named
        return []
    if up["along_gain_mps2"] <= braking:
        return []
    env = scenario.environment
    return [Event("preflight", "environment", 0.0, "warning", (), (
        f"in the run's {env.turbulence_class} turbulence at {up['height_m']:.0f} m (sigma_w = {up['sigma_w_mps']:.2f} "
        f"m/s, L_w = {up['L_w_m']:.0f} m) an updraft of {up['updraft_mps']:.2f} m/s, sustained over "
        f"{up['sustained_s']:.1f} s, comes with even odds within {scenario.duration_s:g} s; "
        f"holding its height in it a UAV at {up['airspeed_mps']:.1f} m/s gains "
        f"{up['along_gain_mps2']:.2f} m/s^2 along its path, more than the {braking:.2f} m/s^2 its drag takes away at "
        "zero thrust: expect UAVs to run ahead of their slots while it lasts (the point masses fly no turbulence)"),
        figures={**up, "braking_mps2": braking})]


def region_events(cert: dict[str, Any] | None) -> list[Event]:
    """The pre-flight warning of the certificate's ``region`` block (none when it is not applicable); a block
    the time budget cut short is a warning too: the check before the flight was not made."""
    region = (cert or {}).get("region") or {}
    status = region.get("status")
    loop = "the aircraft's loop" if region.get("reference") else "the loop"
    if status == "error":
        return [Event("preflight", "aircraft", 0.0, "warning", (),
                      f"the region of attraction of {loop} could not be computed (an internal error, exit code 1): "
                      + str(region.get("reason", "")))]
    if status == "not_certified":
        return [Event("preflight", "aircraft", 0.0, "warning", (),
                      f"no region of attraction of {loop} is certified under the aircraft's acceleration box: "
                      + str(region.get("reason", "")))]
    if status == "skipped":
        return [Event("preflight", "aircraft", 0.0, "warning", (),
                      f"the region of attraction of {loop} under the aircraft's acceleration box was not searched "
                      "to the end: " + str(region.get("reason", "")))]
    if status != "certified" or region.get("inside"):
        return []
    v, frac = region.get("v_initial"), region.get("covered_fraction")
    share = "none" if not frac else f"{100 * frac:.3g} %"
    return [Event("preflight", "aircraft", 0.0, "warning", (), (
        f"the initial state lies outside the certified region of attraction of {loop} (V = {v:.3g}, the "
        f"certificate covers {share} of the initial error)"), figures={"v_initial": v, "covered_fraction": frac})]


def fly_models(scenario, progress: bool = False, model=None, model_error: str | None = None) -> RunResult:
    """The scenario's runs (not yet judged): the reference alone, or JSBSim, its reference and point mass."""
    if scenario.model == "reference":
        if scenario.faults:
            from cosim.pointmass import reference_with_faults

            return reference_with_faults(scenario)
        from cosim.reference import simulate_scenario

        return simulate_scenario(scenario)
    from cosim.coordinator import fly

    return fly(scenario, progress=progress, pointmass_model=model, pointmass_error=model_error)


def judge(result: RunResult, cert: dict[str, Any] | None, tolerance_m: float | None = None) -> None:
    """Attach the certificate, the metrics and the monitors' verdict to ``result`` (in place)."""
    from cosim import metrics
    from cosim.monitors import judge_run

    sc = result.scenario
    result.certificate = cert
    result.summary = metrics.summarize(result, sc.monitors.tolerance_m if tolerance_m is None else tolerance_m,
                                       sc.monitors.settle_dwell_s)
    judge_run(result, preflight_events(sc, cert))
