"""The HTML report: content, robustness to incomplete runs, and rendering in headless Chromium.

Runs are built here from synthetic arrays with the documented channel names (the report must not
care who produced a RunResult). The Chromium tests open a copy of the page with a probe script first in
its head that records every load or script error, console error or warning, refused or made request and
remote link, checks each image decoded (naturalWidth > 0), and logs what it found to the console, which
the test reads from Chromium's log (:func:`probe_in_chromium`).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from cosim import metrics
from cosim.errors import InputError
from cosim.outcomes import Event, Outcome
from cosim.report import plots, render_report, write_report
from cosim.results import RunResult, Status, Trajectory
from cosim.scenario import Scenario
from cosim.stability.certificate import Bound, Certificate, CertStatus

PAPER_OFFSETS = [[0.0, 50.0, 0.0], [0.0, -50.0, 0.0], [50.0, 0.0, 0.0]]


def make_scenario(n: int = 3, **over) -> Scenario:
    if n == 3:
        offsets = PAPER_OFFSETS
        topology = {"kind": "paper"}
    else:  # a line abreast, 40 m apart
        offsets = [[0.0, 40.0 * (i - (n - 1) / 2), 0.0] for i in range(n)]
        topology = {"kind": "ring"}
    data = {
        "name": f"synthetic-{n}",
        "description": "synthetic run for the report tests",
        "seed": 3,
        "duration_s": 40.0,
        "agents": {"count": n, "offsets_m": offsets},
        "topology": topology,
        "delay": {"kind": "sinusoidal", "max_delay_s": 0.7, "max_rate": 0.5},
        "reference": {"position_m": [100.0, 100.0, -300.0], "velocity_mps": [20.0, 0.0, 0.0]},
        "integration": {"output_rate_hz": 10.0},
    }
    data.update(over)
    return Scenario.model_validate(data)


def _converging(sc: Scenario, t: np.ndarray, rate: float, seed: int) -> Trajectory:
    """q_i = q0 + c_i + e^{-rate t} (a_i + (b_i + rate a_i) t): the error and its exact derivative."""
    rng = np.random.default_rng(seed)
    n = sc.agents.count
    q0, p0, _ = sc.reference_state(t)
    a = rng.uniform(-80, 80, size=(n, 3)) * [1, 1, 0.05]
    b = rng.uniform(-3, 3, size=(n, 3)) * [1, 1, 0.05]
    c = b + rate * a
    decay = np.exp(-rate * t)[:, None, None]
    tt = t[:, None, None]
    qbar = decay * (a[None] + c[None] * tt)
    pbar = decay * (b[None] - rate * c[None] * tt)
    ubar = decay * (-rate * b[None] - rate * c[None] + rate**2 * c[None] * tt)
    return Trajectory(t, q0[:, None] + sc.offsets[None] + qbar, p0[:, None] + pbar, ubar)


def synthetic_result(n: int = 3, jsbsim: bool = True, diverge_at: float | None = None, certificate: bool = True,
                     channels: bool = True, **scenario_over) -> RunResult:
    sc = make_scenario(n, **scenario_over)
    t = sc.integration.output_times(sc.duration_s)
    ref = _converging(sc, t, rate=0.5, seed=1)
    jsb = None
    if jsbsim:
        jsb = _converging(sc, t, rate=0.35, seed=1)
        jsb.q[:, :, 2] += 2.0 * np.sin(0.3 * t)[:, None]  # altitude wander a 6-DOF model would show
        if channels:
            k = np.arange(n)[None, :]
            raw_bank = 0.9 * np.exp(-0.1 * t)[:, None] * np.sin(0.6 * t[:, None] + k)
            lim = np.deg2rad(35.0)
            lift_raw = 130.0 * (1 + 1.5 * np.exp(-0.2 * t)[:, None] * np.cos(0.4 * t[:, None] + k))
            thrust_raw = 20.0 + 30.0 * np.exp(-0.15 * t)[:, None] * np.sin(0.5 * t[:, None] - k)
            speed = np.linalg.norm(jsb.p, axis=-1)
            jsb.channels = {
                "airspeed_mps": speed,
                "cmd_bank_rad": np.clip(raw_bank, -lim, lim),
                "sat_bank": (np.abs(raw_bank) > lim).astype(float),
                "cmd_lift_n": np.clip(lift_raw, 40.0, 260.0),
                "sat_load": ((lift_raw > 260.0) | (lift_raw < 40.0)).astype(float),
                "cmd_thrust_n": np.clip(thrust_raw, 0.0, 45.0),
                "sat_thrust": ((thrust_raw > 45.0) | (thrust_raw < 0.0)).astype(float),
                "aileron": np.clip(raw_bank * 1.5, -1, 1),
                "elevator": np.clip(-0.1 - 0.002 * (lift_raw - 130), -1, 1),
                "rudder": 0.05 * np.sin(0.2 * t)[:, None] + 0 * k,
                "throttle": np.clip(thrust_raw / 45.0, 0, 1),
                "roll_rad": np.clip(raw_bank, -lim, lim),
                "pitch_rad": np.full((len(t), n), 0.03),
                "heading_rad": np.arctan2(jsb.p[..., 1], jsb.p[..., 0]),
            }
    # Sinusoidal delay on every link of the graph, NaN where there is no link.
    adj = sc.build_topology().adjacency
    d, rho = sc.delay.max_delay_s, sc.delay.max_rate
    tau = 0.5 * d * (1 + np.sin(2 * rho / d * t))
    delays = np.where(adj[None] > 0, tau[:, None, None] + 0 * adj[None], np.nan)
    status = Status(kind="completed", time_s=float(t[-1]))
    if diverge_at is not None:
        cut = t > diverge_at
        for traj in (x for x in (jsb if jsb is not None else ref,) if x is not None):
            traj.q[cut] = np.nan
            traj.p[cut] = np.nan
            traj.u[cut] = np.nan
            for arr in traj.channels.values():
                arr[cut] = np.nan
        status = Status(kind="diverged", reason="stall: airspeed 11.2 m/s below 12.5 m/s", time_s=diverge_at,
                        agent=1, advice="lower the gains or widen flight.max_bank_deg")
    cert = None
    if certificate:
        cert = {"criteria": {
            "paper": Certificate("paper", CertStatus.CERTIFIED, "feasible", 0.7, Bound("value", 0.71),
                                 verified=True).to_dict(),
            "delay_independent": Certificate("delay_independent", CertStatus.NOT_CERTIFIED, "infeasible", 0.7,
                                             Bound("value", 0.0)).to_dict(),
            "small_gain": Certificate("small_gain", CertStatus.CERTIFIED, "rho(M) = 0.797 < 1", 0.7, Bound.every(),
                                      0.157, True, details={"radius": 0.797}).to_dict(),
        }, "exact_margin_s": None, "exact_margin": {"value_s": None, "infinite": True, "lower_bound": False,
                                                    "label": "shared constant delay"},
            "certified_by": ["paper", "small_gain"], "loop": {"summary": "compensated law, one shared delay"}}
    result = RunResult(sc, ref, jsb, delays, status, cert)
    result.summary = metrics.summarize(result)
    return result


def add_events(res: RunResult) -> RunResult:
    """Known events and outcomes (messages as the monitors and the fault timeline word them) on a synthetic
    3-UAV result of 40 s: a reference warning, a JSBSim loss of separation, a link outage, a lost UAV and a
    sustained saturation; JSBSim did not converge, the reference did."""
    end = float(res.t[-1])
    res.events = [
        Event("separation", "reference", 3.0, "warning", (0, 1), "UAV 1 and UAV 2 8.00 m apart at 3.20 s "
              "(safety distance 10 m)", 3.5, {"min_distance_m": 8.0}),
        Event("separation", "jsbsim", 5.0, "safety", (0, 1), "UAV 1 and UAV 2 4.20 m apart at 5.30 s "
              "(safety distance 10 m)", 6.0, {"min_distance_m": 4.2}),
        Event("fault", "network", 8.0, "info", (0, 2), "link UAV 1 <-> UAV 3 down from 8 s to 15 s: the UAVs "
              "stay connected and re-form on the remaining graph", 15.0, {"fault": "link_down"}),
        Event("fault", "network", 12.0, "info", (2,), "UAV 3 lost at 12 s: the UAVs stay connected and re-form "
              "on the remaining graph", None, {"fault": "uav_loss"}),
        Event("saturation", "jsbsim", 30.0, "degraded", (1,), "UAV 2 at bank limit 80 % of the final 10 s", end,
              {"flag": "sat_bank", "share_final": 0.8}),
    ]
    res.outcomes = {"jsbsim": Outcome("not_converged", "formation error 3.1 m > 1 m at the end", end, (1,),
                                      "fly longer or lower the gains"),
                    "reference": Outcome("converged", "formation error < 1 m from 13.4 s", 13.4)}
    for model, outcome in res.outcomes.items():  # where cosim.monitors.judge_run keeps them for summary.json
        res.summary.setdefault(model, {})["outcome"] = outcome.to_dict()
    return res


# ----- content ----------------------------------------------------------------------------------
def _images(html: str) -> list[str]:
    return re.findall(r'<img[^>]*src="([^"]+)"', html)


def without_plotlyjs(html: str) -> str:
    """The page without the plotly.js library it inlines (exactly once, or the assertion fails): the library's
    own text names URLs (map tiles, licences) that it fetches only for trace types the replay never uses."""
    from plotly.offline import get_plotlyjs

    lib = get_plotlyjs()
    assert html.count(lib) == 1
    return html.replace(lib, "")


def test_report_is_self_contained_and_complete(tmp_path):
    res = synthetic_result()
    path = write_report(res, tmp_path)
    html = path.read_text()
    assert path.name == "report.html" and (tmp_path / "flight.acmi").is_file()
    # Self-contained: no URL a browser would fetch, every image inline; the page forbids fetching anything.
    own = without_plotlyjs(html)
    assert not re.search(r'(src|href)\s*=\s*["\']?\s*(https?:)?//', own, re.I)
    assert "http://" not in own and "https://" not in own
    assert "Content-Security-Policy\" content=\"default-src 'none';" in html
    imgs = _images(html)
    assert len(imgs) == 9  # 6 common figures + commands, surfaces, deviation
    assert all(src.startswith("data:image/png;base64,") for src in imgs)
    assert "figerror" not in html.split("</style>")[1]
    # The paper's claims are confronted with numbers computed here, independently of the report:
    # the paper's offsets demand 100 m and 70.71 m, not "50 m spacing".
    assert "does not hold: no pair is 50 m apart" in html
    assert "100.0 m (UAV 1–2)" in html and "70.7 m (UAV 1–3)" in html
    # The certificate is rendered with each criterion's status and typed bound, and the exact margin too.
    cert_part = html.split('id="certificate"')[1].split('id="summary"')[0]
    assert "Vector small gain" in cert_part and "0.797" in cert_part
    assert "every d" in cert_part and "not certified" in cert_part and "infinite (no root ever crosses)" in cert_part
    assert "compensated law, one shared delay" in cert_part
    # The summary table carries the measured 1 % convergence time of the reference.
    c1 = res.summary["reference"]["convergence_time_1pct_s"]
    assert f"{c1:.4g}" in html
    # ... and confronts it with the paper's 30 s (the synthetic reference settles in ~13 s).
    assert c1 < 20 and f"does not hold: reference {c1:.1f} s" in html


def test_table2_note_reports_the_paper_lmi_as_infeasible_when_it_is():
    """THEORY.md 2.2: the paper's LMI as printed is infeasible at (0.7, 0.5), which Table 2 calls
    feasible; a certificate saying so must produce a plain "does not hold"."""
    from cosim.report.html import paper_notes

    res = synthetic_result()
    res.certificate = {"criteria": {"paper": Certificate("paper", CertStatus.NOT_CERTIFIED, "", 0.7,
                                                         Bound("value", 0.35)).to_dict(),
                                    "jensen": Certificate("jensen", CertStatus.CERTIFIED, "", 0.7,
                                                          Bound("value", 0.75), verified=True).to_dict()},
                       "exact_margin_s": None, "d": 0.7, "rho": 0.5}
    notes = {n.topic: n for n in paper_notes(res)}
    assert notes["LMI feasibility (Table 2)"].verdict == "does not hold"
    assert "infeasible here" in notes["LMI feasibility (Table 2)"].run
    assert notes["Delay margin"].verdict == "does not hold" and "unbounded" in notes["Delay margin"].run


def test_literal_law_note_matches_the_closed_form_steady_error():
    """With the printed law, tau = 0.7 s and p0 = 20 m/s on the paper's graph, THEORY.md 2.1 gives
    along-track errors -17.5, -17.5, -21.0 m (from (L + I) x = deg p0 tau, solved by hand)."""
    res = synthetic_result(control={"law": "literal"}, delay={"kind": "constant", "max_delay_s": 0.7})
    res.delays_s = np.where(np.isfinite(res.delays_s), 0.7, np.nan)
    from cosim.report.html import literal_law_steady_error, paper_notes

    np.testing.assert_allclose(literal_law_steady_error(res), [-17.5, -17.5, -21.0], atol=1e-9)
    note = next(n for n in paper_notes(res) if n.topic.startswith("Law as printed"))
    assert "-17.5, -17.5, -21.0 m" in note.run and note.verdict.startswith("does not hold")


def test_diverged_reference_only_run_without_certificate_or_channels(tmp_path):
    res = synthetic_result(jsbsim=False, diverge_at=12.0, certificate=False)
    html = write_report(res, tmp_path).read_text()
    status = html.split('id="status"')[0].rsplit("<div", 1)[1] + html.split('id="status"')[1].split("</div>\n")[0]
    assert "bad" in status and "DIVERGED at t = 12.00 s" in html and "UAV 2 (agent index 1)" in html
    assert "stall: airspeed 11.2 m/s" in html
    assert "No certificate was computed" in html
    assert len(_images(html)) == 6 and "figerror" not in html.split("</style>")[1]


def test_missing_channels_and_delays_still_render(tmp_path):
    res = synthetic_result(channels=False, diverge_at=25.0)
    res.delays_s = None
    res.summary = {}
    html = write_report(res, tmp_path, acmi=False, replay=False).read_text()
    assert not (tmp_path / "flight.acmi").exists()
    assert len(_images(html)) == 9 and "figerror" not in html.split("</style>")[1]
    assert "No summary metrics" in html
    # Without the replay the page has no script at all, and no replay section.
    assert "<script" not in html and 'id="replay"' not in html
    # Same result, same bytes (no timestamps, deterministic PNG encoding).
    assert render_report(res, acmi=False, replay=False) == html


def test_many_agents_are_summarised_and_fast():
    res = synthetic_result(n=30, duration_s=20.0)
    start = time.perf_counter()
    fig = plots.plot(res, "delays")
    # 30 agents on a ring: 60 directed links drawn as one band plus 3 sample links, not 60 curves.
    assert len(fig.axes[0].lines) <= 6
    html = render_report(res)
    assert len(_images(html)) == 9 and "figerror" not in html.split("</style>")[1]
    assert time.perf_counter() - start < 60  # a loose guard against pathological slowness only


def test_plot_kinds_and_bad_kind():
    res = synthetic_result(n=3, duration_s=10.0)
    for kind in plots.KINDS:
        fig = res.plot(kind)
        assert fig.axes, kind
    with pytest.raises(InputError, match="kind"):
        plots.plot(res, "nonsense")


# ----- headless Chromium ------------------------------------------------------------------------
PROBE = """<script>
(function () {
  var errors = [], blocked = [];
  window.addEventListener('error', function (e) {
    errors.push(e.message || ('failed to load ' + (e.target && (e.target.src || e.target.href))));
  }, true);
  document.addEventListener('securitypolicyviolation', function (e) {
    blocked.push(e.violatedDirective + ' ' + e.blockedURI);
  });
  ['error', 'warn'].forEach(function (level) {
    var orig = console[level];
    console[level] = function () { errors.push('console.' + level + ': ' + Array.from(arguments).join(' '));
                                   orig.apply(console, arguments); };
  });
  function finish(extra) {
    var imgs = Array.from(document.images);
    var bad = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); })
                  .map(function (i) { return i.alt; });
    var remote = Array.from(document.querySelectorAll('[src], [href]'))
      .map(function (el) { return el.getAttribute('src') || el.getAttribute('href'); })
      .filter(function (u) { return /^\\s*(https?:)?\\/\\//i.test(u); });
    var fetched = performance.getEntriesByType('resource').map(function (r) { return r.name; })
      .filter(function (u) { return !/^(data|blob):/.test(u); });
    console.log('COSIM-PROBE ' + JSON.stringify({images: imgs.length, bad: bad, errors: errors, blocked: blocked,
                                                 remote: remote, fetched: fetched, extra: extra,
                                                 width: imgs.map(function (i) { return i.naturalWidth; })}));
  }
  window.addEventListener('load', function () {
    // A page may define window.cosimProbeExtra (a function returning a promise) to act on itself first.
    if (!window.cosimProbeExtra) { finish(null); return; }
    window.cosimProbeExtra().then(finish, function (e) { errors.push('probe: ' + e); finish(null); });
  });
})();
</script>"""


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def _chromium_args(tmp_path: Path) -> list[str]:
    # Software WebGL (SwiftShader) for the replay's 3-D view on machines without a GPU; no host resolves, so
    # that nothing could be fetched even if the page's Content-Security-Policy let it.
    return [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
            "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
            "--hide-scrollbars", "--host-resolver-rules=MAP * ~NOTFOUND",
            f"--user-data-dir={tmp_path / 'chromium-profile'}", "--enable-logging=stderr", "--v=0"]


def probe_in_chromium(html: str, tmp_path: Path, extra_script: str = "",
                      timeout_s: float = 120.0) -> tuple[dict, list[str]]:
    """Open ``html`` with :data:`PROBE` first in its head (and ``extra_script`` at the end of its body) in
    headless Chromium; returns the probe's findings and Chromium's console lines up to them.

    The probe logs its findings to the console, which Chromium writes to stderr; the browser is stopped as
    soon as they arrive. (No virtual time budget: the replay's 3-D view renders continuously, which would
    spend it at a rate that depends on the machine's load.)"""
    import queue
    import signal
    import threading

    probed = html.replace("<head>", "<head>\n" + PROBE, 1).replace("</body>", extra_script + "</body>", 1)
    page = tmp_path / "probe.html"
    page.write_text(probed, encoding="utf-8")
    proc = subprocess.Popen([*_chromium_args(tmp_path), page.as_uri()], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, errors="replace",
                            start_new_session=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stderr], daemon=True).start()
    seen, found = [], None
    deadline = time.monotonic() + timeout_s
    try:
        while found is None and time.monotonic() < deadline and (proc.poll() is None or not lines.empty()):
            try:
                line = lines.get(timeout=0.5)
            except queue.Empty:
                continue
            m = re.search(r'COSIM-PROBE (\{.*\})", source:', line)
            found = json.loads(m.group(1)) if m else None
            seen.append(line)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the browser and its helpers (its own session)
        proc.wait(timeout=30)
    assert found is not None, f"probe did not report; chromium rc={proc.returncode}, log tail: {seen[-20:]}"
    # Chromium's own log: console messages appear as "CONSOLE" lines with --enable-logging. Its performance
    # notices about software rendering (WebGL readbacks on SwiftShader, Canvas2D getImageData hints) are the
    # browser's, not the page's: the page's own console.error / console.warn calls are in the probe's errors.
    console = [ln for ln in seen if ("CONSOLE" in ln or "Uncaught" in ln) and "COSIM-PROBE" not in ln
               and not any(notice in ln for notice in BROWSER_NOTICES)]
    return found, console


#: Chromium's performance notices on a machine without a GPU (see :func:`probe_in_chromium`).
BROWSER_NOTICES = ("GL Driver Message (OpenGL, Performance", "willReadFrequently attribute")


#: Under CI (the variable ``CI`` set, as CI services and ``.ci/run`` do) a missing Chromium fails the test:
#: a skipped rendering test would let CI pass without the report ever being rendered.
IN_CI = bool(os.environ.get("CI"))
needs_chromium = pytest.mark.skipif(
    _chromium() is None and not IN_CI,
    reason="headless Chromium not installed (apt-get install chromium); required when CI is set")


@pytest.mark.chromium
@needs_chromium
def test_report_renders_in_headless_chromium(tmp_path):
    assert _chromium() is not None, "CI is set and headless Chromium is missing (apt-get install chromium)"
    res = add_events(synthetic_result(diverge_at=30.0))
    html = render_report(res)
    # Give the replay a second after the page loaded (plotly.js draws and adds its frames asynchronously).
    settle = """<script>window.cosimProbeExtra = function () {
      return new Promise(function (r) { setTimeout(r, 1000); }).then(function () {
        var gd = document.getElementById('cosim-replay');
        return {drawn: !!gd._fullLayout, frames: gd._transitionData._frames.length}; }); };</script>"""
    report, console = probe_in_chromium(html, tmp_path, settle)
    from cosim.report.replay import replay_figure

    assert report["extra"] == {"drawn": True, "frames": len(replay_figure(res)["frames"])}, report
    assert report["images"] == len(_images(html)) == 10  # 9 figures and the event timeline
    assert report["bad"] == [], report
    assert all(w > 300 for w in report["width"])
    assert report["errors"] == [], report
    # Nothing was fetched or refused, and no element points to a remote URL (the plotly logo's link is off).
    assert report["blocked"] == [] and report["fetched"] == [] and report["remote"] == [], report
    assert console == [], console


# ----- the real pipeline: reference simulator -> save -> report; and `cosim report` -------------
def test_pipeline_literal_law_and_cosim_report_command(tmp_path):
    """The paper's experiment, ideal model, law as printed, constant 0.7 s delay: the simulated
    along-track errors must equal the closed form (L + I) x = -deg p0 tau that the report quotes
    (-17.5, -17.5, -21.0 m; THEORY.md 2.1) -- two independent computations meeting in one page."""
    import tomllib

    from cosim import api
    from cosim.cli import main
    from cosim.scenario import apply_overrides, scenario_from_dict

    root = Path(__file__).resolve().parent.parent
    data = tomllib.loads((root / "scenarios" / "paper.toml").read_text())
    data = apply_overrides(data, {"model": "reference", "control.law": "literal", "delay.kind": "constant",
                                  "duration_s": 40.0, "integration.output_rate_hz": 10.0})
    out = tmp_path / "run"
    res = api.run(scenario_from_dict(data), out=out, certificate=False, report=False)
    np.testing.assert_allclose(res.summary["reference"]["final_along_track_error_m"], [-17.5, -17.5, -21.0],
                               atol=0.05)
    assert not (out / "report.html").exists()

    # `cosim report RUN_DIR` builds report.html and flight.acmi from the saved run.
    assert main(["report", str(out)]) == 0
    html = (out / "report.html").read_text()
    assert "-17.5, -17.5, -21.0 m per UAV" in html  # the closed form
    assert "reference: UAV 1: -17.5, UAV 2: -17.5, UAV 3: -21 m" in html  # the simulation
    assert (out / "flight.acmi").is_file()
    # A folder without results is a user error: exit code 2, no traceback.
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["report", str(empty)]) == 2
    assert main(["report", str(tmp_path / "missing")]) == 2
    # Another run's folder as --out: refused (the report would sit beside that run's files) unless --overwrite;
    # a new folder is fine.
    other = tmp_path / "other"
    other.mkdir()
    (other / "summary.json").write_text("{}")
    assert main(["report", str(out), "--out", str(other), "--no-acmi"]) == 2
    assert not (other / "report.html").exists()
    assert main(["report", str(out), "--out", str(other), "--no-acmi", "--overwrite"]) == 0
    assert main(["report", str(out), "--out", str(tmp_path / "new"), "--no-acmi"]) == 0
    assert (tmp_path / "new" / "report.html").is_file()


def test_certificate_view_follows_the_stability_contract():
    """Every status and bound kind of cosim.stability.certificate is shown as such (no None that means two
    things): a skipped criterion is 'skipped' with its reason, an unbounded one 'every d'."""
    from cosim.report.html import certificate_view

    view = certificate_view({
        "criteria": {
            "wirtinger": Certificate("wirtinger", CertStatus.SKIPPED, "predicted 506 s exceeds the budget of 60 s",
                                     0.7).to_dict(),
            "small_gain": Certificate("small_gain", CertStatus.CERTIFIED, "rho(M) = 0.7967 < 1", 0.7, Bound.every(),
                                      0.16, True).to_dict(),
            "jensen": Certificate("jensen", CertStatus.CERTIFIED, "feasible", 0.7,
                                  Bound("at_least", 1000.0, "cap"), verified=True).to_dict(),
            "paper": Certificate("paper", CertStatus.NOT_APPLICABLE, "needs a rate bound", 0.7).to_dict(),
        },
        "exact_margin_s": 6.1725, "exact_margin": {"value_s": 6.1725, "infinite": False, "lower_bound": False,
                                                   "label": "shared constant delay"},
        "soundness_violations": [], "loop": {"summary": "the loop", "effective_max_delay_s": 0.75},
    })
    rows = {r[0]: dict(zip(view["criteria"].header, r, strict=True)) for r in view["criteria"].rows}
    assert rows["Wirtinger + reciprocally convex"]["status"] == "skipped"
    assert "budget of 60 s" in rows["Wirtinger + reciprocally convex"]["why"]
    assert rows["Wirtinger + reciprocally convex"]["d* (s)"] == "—"
    assert rows["Vector small gain (any delay rate)"]["d* (s)"] == "every d"
    assert rows["Jensen + reciprocally convex"]["d* (s)"] == ">= 1000"
    assert rows["Paper's LMI, as printed"]["status"] == "not applicable"
    other = dict(view["other"].rows)
    assert other["exact constant-delay margin"] == "6.173 s"
    assert other["loop certified"] == "the loop"


# ----- banner and events --------------------------------------------------------------------------
def _banner_part(html: str) -> tuple[str, str]:
    """The banner's opening tag and its content."""
    head, rest = html.split('id="banner"', 1)
    return head.rsplit("<div", 1)[1], rest.split('id="status"')[0]


def test_banner_shows_each_models_outcome_and_the_blocking_events():
    res = add_events(synthetic_result())
    tag, banner = _banner_part(render_report(res, replay=False))
    # cosim.outcomes' table: "not converged" is 3, a safety or degraded event 4, and the most serious wins;
    # a loss of separation (safety) colours the banner red.
    assert "exit code 4: a safety event" in banner and 'class="banner bad"' in tag
    rows = re.findall(r'<tr><td>([^<]*)</td><td class="outcome (\w+)">([^<]*)</td>\s*<td class="num">([^<]*)</td>'
                      r'<td>([^<]*)</td><td>([^<]*)</td><td>([^<]*)</td></tr>', banner)
    assert rows == [
        ("JSBSim", "no", "not converged", "40.00 s", "2", "formation error 3.1 m &gt; 1 m at the end",
         "fly longer or lower the gains"),
        ("reference", "yes", "converged", "13.40 s", "—", "formation error &lt; 1 m from 13.4 s", ""),
    ]
    # Blocking: the JSBSim separation (safety) and the saturation (degraded); the warning and faults are not.
    counts = re.sub(r"<[^>]+>|\s+", " ", banner.split('class="counts">')[1]).split()
    assert " ".join(counts).startswith("2 blocking events ( 1 safety , 0 divergence , 1 degraded ) of 5 in all")


@pytest.mark.parametrize(("outcome", "events", "code", "level"), [
    ("converged", [], 0, "ok"),
    ("converged", [("fault", "info")], 0, "ok"),  # a fault of the network timeline is not a finding
    ("converged", [("saturation", "degraded")], 4, "warn"),  # degraded flight, nothing unsafe
    ("not_converged", [], 3, "warn"),
    ("converged", [("separation", "safety")], 4, "bad"),
    ("diverged", [("divergence", "divergence")], 5, "bad"),
    ("failed", [], 6, "bad"),
])
def test_banner_colour_follows_the_worst_finding(outcome, events, code, level):
    from cosim.report.html import banner_view

    res = synthetic_result(duration_s=5.0)
    res.outcomes = {"jsbsim": Outcome(outcome, "why"), "reference": Outcome("converged", "why")}
    res.events = [Event(kind, "jsbsim", 1.0, sev, (0,), "m", figures={"fault": "jitter"}) for kind, sev in events]
    view = banner_view(res)
    assert (view["code"], view["level"]) == (code, level)
    assert view["headline"].startswith(f"exit code {code}: ")


def test_banner_of_a_result_without_outcomes_says_it_was_not_judged():
    from cosim.report.html import banner_view

    view = banner_view(synthetic_result(duration_s=5.0))
    assert view["code"] is None and view["level"] == "warn" and view["headline"].startswith("not judged")


def test_events_section_lists_every_event_and_draws_the_timeline():
    res = add_events(synthetic_result())
    html = render_report(res, replay=False)
    part = html.split('<h2 id="events">')[1].split('<h2 id="scenario">')[0]
    rows = re.findall(r'<tr><td class="num">([^<]*)</td><td>([^<]*)</td><td>([^<]*)</td>\s*'
                      r'<td class="sev (\w+)">\w+</td><td>([^<]*)</td><td>([^<]*)</td></tr>', part)
    assert [r[:5] for r in rows] == [
        ("3.00–3.50", "reference", "separation", "warning", "1, 2"),
        ("5.00–6.00", "JSBSim", "separation", "safety", "1, 2"),
        ("8.00–15.00", "network", "fault: link_down", "info", "1, 3"),
        ("12.00", "network", "fault: uav_loss", "info", "3"),
        ("30.00–40.00", "JSBSim", "saturation", "degraded", "2"),
    ]
    assert rows[1][5] == "UAV 1 and UAV 2 4.20 m apart at 5.30 s (safety distance 10 m)"
    assert len(_images(part)) == 1 and len(_images(html)) == 10  # the timeline beside the 9 figures
    # Without events: a sentence, no timeline figure.
    quiet = render_report(synthetic_result(duration_s=5.0), replay=False)
    assert "No events in this result" in quiet and len(_images(quiet)) == 9


def test_timeline_figure_puts_each_event_on_its_models_row():
    from matplotlib.collections import PathCollection, PolyCollection

    res = add_events(synthetic_result())
    ax = plots.plot(res, "timeline").axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["JSBSim", "reference", "network"]
    starts = sorted(tuple(map(float, c.get_offsets()[0])) for c in ax.collections if isinstance(c, PathCollection))
    assert starts == [(3.0, 1.0), (5.0, 0.0), (8.0, 2.0), (12.0, 2.0), (30.0, 0.0)]
    # One bar per lasting event (the lost UAV has no end), spanning its duration.
    bars = sorted(tuple(np.round(c.get_paths()[0].get_extents().intervalx, 6))
                  for c in ax.collections if isinstance(c, PolyCollection))
    assert bars == [(3.0, 3.5), (5.0, 6.0), (8.0, 15.0), (30.0, 40.0)]
    assert ax.get_xlim() == (0.0, 40.0)


def test_events_and_outcomes_survive_save_and_load(tmp_path):
    """`cosim report RUN_DIR` rebuilds the banner and the events from summary.json."""
    from cosim.report.html import banner_view, events_table

    res = add_events(synthetic_result())
    res.save(tmp_path, csv=False)
    back = RunResult.load(tmp_path)
    assert events_table(back).rows == events_table(res).rows and len(events_table(back).rows) == 5
    assert banner_view(back) == banner_view(res)


def test_sweep_aggregate_shows_no_spread_for_a_single_value():
    """Over two seeds where the metric exists in one run only, the aggregate shows that value with (1/2), not
    '± 0' as if two values agreed."""
    from types import SimpleNamespace

    import pandas as pd

    from cosim.report.sweep import _section_aggregate

    table = pd.DataFrame({"part": ["main", "main"], "label": [None, None], "seed": [1, 2],
                          "status": ["completed", "completed"], "ref.convergence_time_s": [7.05, None]})
    plan = SimpleNamespace(override_keys=["seed"], spec=SimpleNamespace(tolerance_m=1.0))
    html = _section_aggregate(SimpleNamespace(table=table, plan=plan))["tables"][0]
    assert "7.05 (1/2)" in html and "±" not in html
