"""Converged physics: every plant's integration step and the check that it is fine enough.

Each plant that integrates a continuous model takes the option ``substep_scale`` (an
integer factor [-] on its default number of sub-steps per period; the control period is
unchanged): the electric joint (``ElectricJointParams.n_sub``), the physical hydraulic joint
(``hydraulic_physical_kernel.N_SUB``) and the limb chain (``LimbPlant``'s sub-step rule). The
convergence rule: an experiment's metrics at the default step and at ``substep_scale=4``
agree within ``REL_TOL`` (1 %) of the finer value, or within the metric's floor
(``metric_floor``: what the metric cannot resolve below, by its unit), whichever is larger.
``compare`` applies it; tests/test_convergence.py runs it on every experiment and shipped
robot, docs/convergence.md gives the table.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from jointlab.params import Param

#: the plant option: integration sub-steps / the default's [-]
SUBSTEP_OPTION = Param("substep_scale", 1, "integration sub-steps / the default's [-] (the "
                       "convergence check runs 4; docs/convergence.md)", 1, 64, kind="int")
#: the convergence check's refinement [-] and relative tolerance [-]
FINER = 4
REL_TOL = 0.01

#: absolute floors by the metric name's unit: below these a difference is not physics a lab
#: would resolve (the sensors' one count or noise of docs/sensing.md, or the metric's own
#: grid). The unit is the last unit token of the name (``_rad_s`` counts as one; a case
#: suffix after it, ``_w0.3_t5``, is skipped); a compound unit (``_nm_per_rad``) has none.
FLOORS: dict[str, tuple[float, str]] = {
    "stderr": (math.inf, "a fit's standard error: the scatter of the noise, not a physical "
               "quantity (reported, never judged)"),
    "pct": (0.1, "an error in percent: 0.1 percentage point"),
    "ratio": (1e-3, "ratios: 0.1 %"),
    "rel": (1e-3, "relative errors: 0.1 % of the reference"),
    "frac": (1e-3, "fractions: 0.1 %"),
    "rad_s": (2e-3, "rad/s: the elbow's velocity noise (0.002 rad/s rms)"),
    "rad": (2e-5, "rad: two counts of a 19-bit joint encoder (1.2e-5 rad)"),
    "nm": (1e-2, "N m: a fifth of the strain gauge's noise (0.05 N m), three counts of its "
           "16-bit reading"),
    "n": (1e-2, "N: the N m floor over a 1 m lever"),
    "s": (2e-3, "s: two control periods (a time found on the 1 kHz grid)"),
    "ms": (0.5, "ms: half a control period"),
    "hz": (1e-2, "Hz: the frequency grid of a 100 s record"),
    "db": (0.1, "dB: a margin read off a frequency grid"),
    "deg": (0.5, "deg: a phase read off a frequency grid"),
}
#: a metric of no listed unit: 1e-6 absolute (dimensionless numbers, compound units)
DEFAULT_FLOOR = 1e-6
#: metrics that are the machine's wall-clock time [s] (the identification's fit time), not
#: physics: ``compare`` leaves them out (they move with the load on every run)
WALL_CLOCK = frozenset({"fit_time_s"})


def metric_unit(name: str) -> str | None:
    """The unit token of metric ``name`` that sets its floor (``FLOORS``), or None."""
    tok = name.lower().split("_")
    for i in range(len(tok) - 1, -1, -1):
        t = tok[i]
        if t == "s" and i > 0 and tok[i - 1] == "rad":
            t, i = "rad_s", i - 1
        if t in FLOORS:
            return None if i > 0 and tok[i - 1] == "per" else t
    return None


def metric_floor(name: str) -> float:
    """The absolute floor of metric ``name`` (``FLOORS`` by its unit, else
    ``DEFAULT_FLOOR``)."""
    u = metric_unit(name)
    return DEFAULT_FLOOR if u is None else FLOORS[u][0]


def differs(name: str, coarse: float, fine: float) -> bool:
    """Whether one metric moves past the rule between the default step (coarse) and the
    finer one: |coarse - fine| > max(REL_TOL |fine|, floor). NaN on one side only, or
    infinities that differ, count as a difference."""
    if isinstance(coarse, bool) or isinstance(fine, bool):
        return coarse != fine
    a, b = float(coarse), float(fine)
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) != math.isnan(b)
    if math.isinf(a) or math.isinf(b):
        return a != b
    return abs(a - b) > max(REL_TOL * abs(b), metric_floor(name))


def compare(coarse: Mapping[str, float], fine: Mapping[str, float]
            ) -> dict[str, tuple[float, float]]:
    """The metrics (numbers only) that break the rule: name -> (coarse, fine). A metric in
    one run only is reported with NaN for the other; ``WALL_CLOCK`` metrics are left out."""
    out = {}
    for k in sorted((set(coarse) | set(fine)) - WALL_CLOCK):
        a, b = coarse.get(k, math.nan), fine.get(k, math.nan)
        if not all(isinstance(v, int | float) for v in (a, b)):
            continue
        if k not in coarse or k not in fine or differs(k, a, b):
            out[k] = (a, b)
    return out


__all__ = ["DEFAULT_FLOOR", "FINER", "FLOORS", "REL_TOL", "SUBSTEP_OPTION", "WALL_CLOCK",
           "compare", "differs", "metric_floor", "metric_unit"]
