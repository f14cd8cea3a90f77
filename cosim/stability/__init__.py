"""Stability of the delayed formation loop that is flown (THEORY.md sections 1-6).

* :mod:`.loop` -- :class:`LoopDescription`: the loop a scenario really flies (law variant, shared or per-link
  delays, network semantics, the law's sample-and-hold, the aircraft's response), and its per-axis delay
  systems; :func:`loop_from_scenario`.
* :mod:`.criteria` -- the criteria as objects that say whether they apply and certify
  (paper, delay_independent, jensen, wirtinger, small_gain); :mod:`.certificate` -- the typed result.
* :mod:`.report` -- :func:`certify_loop`, :func:`certify_scenario`, :func:`certify_topology`, :func:`paper_table`.
* :mod:`.margin` -- the exact constant-delay margin of each loop; :mod:`.spectrum` -- crossings and roots.
* :mod:`.jensen`, :mod:`.lmi`, :mod:`.smallgain` -- the certificates; :mod:`.verify` -- the independent checks.
* :mod:`.error_system` -- ``(A0, A1)`` per axis and the exact symmetry splitting.
* :mod:`.saturation` -- the loop with its acceleration saturation made explicit, the region-of-attraction
  LMI and its check; :mod:`.region` -- the certified region for a scenario (the aircraft's loop and the
  reference's; :func:`certify_region`, :func:`scenario_region`) and whether the initial state lies inside.
"""

from cosim.stability.certificate import Bound, Certificate, CertStatus
from cosim.stability.criteria import CRITERION_NAMES, Options
from cosim.stability.error_system import error_system
from cosim.stability.loop import AxisLag, LoopDescription, ideal_loop, loop_from_scenario
from cosim.stability.margin import ExactMargin, consensus_margin, consensus_rightmost_roots, loop_margin
from cosim.stability.region import certify_region, scenario_region
from cosim.stability.report import (
    CertificateReport,
    certify_loop,
    certify_scenario,
    certify_topology,
    json_default,
    paper_table,
)
from cosim.stability.spectrum import exact_margin, rightmost_roots

#: legacy name of :func:`certify_topology`
certify = certify_topology
CRITERIA = CRITERION_NAMES

__all__ = [
    "CRITERIA",
    "AxisLag",
    "Bound",
    "CertStatus",
    "Certificate",
    "CertificateReport",
    "ExactMargin",
    "LoopDescription",
    "Options",
    "certify",
    "certify_loop",
    "certify_region",
    "certify_scenario",
    "certify_topology",
    "consensus_margin",
    "consensus_rightmost_roots",
    "error_system",
    "exact_margin",
    "ideal_loop",
    "json_default",
    "loop_from_scenario",
    "loop_margin",
    "paper_table",
    "rightmost_roots",
    "scenario_region",
]
