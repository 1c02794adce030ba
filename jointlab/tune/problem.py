"""What ``jointlab tune`` tunes for an experiment: its gain keys, their search bounds, an
analytic start, and the batch evaluation of designs (metrics + margins + companion runs).

Families (from the experiment's keys):

* hydraulic (it has ``k_torque``): K_torque and K_od, plus K_pos and K_vel where it has a
  position loop; margins from ``margins.case_margins``, the loops as they run (with the
  plant's sensing delay): the torque loop, and with a position loop the position loop and
  the input loop (every path at the valve command; on the torque stack the limb floats, a
  pole at z ~ 1 that the input loop's margins would read as touching -1 at DC, so it is
  reported but not required there);
  ``stiffness_nm_per_rad`` / ``max_deflection_rad`` from a companion run of
  ``hyd-stiffness`` with the same gains and plant keys (an experiment of its own otherwise
  has no static stiffness).
* electric (it has ``kp`` and ``kd_max``, the TBVC experiments): the LLTC's kp, ki, kdt,
  kd_ref and the TBVC cap kd_max; margins from ``design.electric.tbvc_margins``.

A gain given with ``--set`` is held at that value and not tuned. The plant is whatever the
experiment's ``plant`` key takes (built by the experiment itself), so a plant file accepted
there is accepted here.
"""

from __future__ import annotations

import contextvars
import math
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from jointlab import experiments
from jointlab.batch import run_batch
from jointlab.design import margins
from jointlab.experiments.gains import family_of
from jointlab.experiments.spec import Experiment
from jointlab.plants.base import HydraulicPlant

#: the experiment whose run gives the static stiffness of a hydraulic position stack
STIFFNESS_EXPERIMENT = "hyd-stiffness"
#: metrics that only the companion run gives
COMPANION_METRICS = ("stiffness_nm_per_rad", "max_deflection_rad")
#: search range of a gain: its default / SPAN to its default * SPAN (log scale), inside the
#: key's own allowed range
SPAN = 50.0
#: metrics a diverged or failed design gets (every spec on it then fails)
_FAILED: dict[str, float] = {}


@dataclass(frozen=True)
class Gain:
    """One tuned key: search bounds [lo, hi] (log scale when ``log``), its unit, a start."""

    key: str
    lo: float
    hi: float
    log: bool
    unit: str
    start: float

    def to_x(self, v: float) -> float:
        """Value -> optimiser coordinate."""
        return math.log10(v) if self.log else v

    def from_x(self, x: float) -> float:
        """Optimiser coordinate -> value (inside [lo, hi])."""
        v = 10.0 ** x if self.log else x
        return float(min(max(v, self.lo), self.hi))


@dataclass
class Problem:
    """An experiment, the fixed ``--set`` keys, the gains to tune and how to evaluate."""

    name: str
    family: str  # "hydraulic" | "electric"
    sets: dict[str, Any]
    gains: list[Gain]
    fixed_gains: dict[str, Any]
    loops: tuple[str, ...]
    companion: bool = False
    dt: float = 1e-3  # the plant's control period [s] (a delay margin in periods is k dt)
    evaluations: int = 0
    archive: list[tuple[dict, list[dict]]] = field(default_factory=list)
    #: the metrics of every variant run so far, by ``_variant_key``
    _seen: dict[tuple, dict] = field(default_factory=dict, repr=False)

    @property
    def experiment(self) -> Experiment:
        return experiments.get(self.name)

    def gains_of(self, x: Sequence[float] | np.ndarray) -> dict[str, float]:
        """Optimiser coordinates -> {key: value}."""
        return {g.key: g.from_x(float(v)) for g, v in zip(self.gains, x, strict=True)}

    def evaluate(self, designs: Sequence[Mapping[str, float]],
                 perturbations: Sequence[Mapping[str, float]] = ({},)) -> list[list[dict]]:
        """Metrics (with margins, and the companion's when asked) of every design under
        every perturbation: out[design][perturbation]. A design whose run diverges or fails
        gets {} (every spec on it fails)."""
        variants = [{**self.sets, **d, **p} for d in designs for p in perturbations]
        # a variant met before (a search's first population holds designs the one before
        # ran; a design on the bounds comes back) is not run again: its runs are
        # deterministic, so its metrics are those it had
        keys = [_variant_key(var) for var in variants]
        # each new variant once, in the order first met (equal keys: equal variants)
        todo = {k: var for k, var in zip(keys, variants, strict=True) if k not in self._seen}
        self._seen.update(zip(todo, self._run(list(todo.values())), strict=True))
        out = [dict(self._seen[k]) for k in keys]
        self.evaluations += len(variants)
        n = len(perturbations)
        grouped = [out[j * n:(j + 1) * n] for j in range(len(designs))]
        for d, ms in zip(designs, grouped, strict=True):
            self.archive.append((dict(d), ms))
        return grouped

    def _run(self, variants: Sequence[Mapping[str, Any]]) -> list[dict]:
        """The metrics (with margins and the companion's) of each variant, run."""
        if not variants:
            return []
        # the companion runs and the margins in threads beside the experiment's runs: the
        # compiled loops release the GIL (the physical plant's, ``fast.physical.run_jobs``),
        # so the Python of one overlaps the loops of another; each is what it is alone
        with ThreadPoolExecutor(2) as pool:  # (each in the caller's context: margins.disabled)
            comp_f = pool.submit(contextvars.copy_context().run, self._companion,
                                 variants) if self.companion else None
            marg_f = pool.submit(contextvars.copy_context().run, self._all_margins, variants)
            with margins.disabled():
                df = run_batch(self.name, variants, checked=True)
            rows = df.to_dict("records")
            comp = None if comp_f is None else comp_f.result()
            margs = marg_f.result()
        keys = {p.name for p in self.experiment.params}
        out: list[dict] = []
        for i in range(len(variants)):
            r = rows[i]
            if r["diverged"] or r["error"]:
                out.append(dict(_FAILED))
                continue
            m = {k: float(v) for k, v in r.items() if k not in keys and _is_metric(k, v)}
            if comp is not None:
                c = comp[i]
                for k in COMPANION_METRICS:
                    m[k] = math.nan if (c["diverged"] or c["error"]) else float(c[k])
            mg = margs[i]
            if isinstance(mg, BaseException):  # raised by the margins of a design that ran
                raise mg
            m.update(mg)
            out.append(m)
        return out

    def _companion(self, variants: Sequence[Mapping[str, Any]]) -> list[dict]:
        """The rows of the companion experiment (``STIFFNESS_EXPERIMENT``) of each variant
        (its keys of the variant: gains and plant)."""
        cexp = experiments.get(STIFFNESS_EXPERIMENT)
        keys = {p.name for p in cexp.params}
        cvars = [{k: v for k, v in var.items() if k in keys} for var in variants]
        with margins.disabled():
            return run_batch(STIFFNESS_EXPERIMENT, cvars).to_dict("records")

    def _all_margins(self, variants: Sequence[Mapping[str, Any]]
                     ) -> list[dict[str, float] | BaseException]:
        """``margins`` of each variant, or what it raised (kept for the variants whose runs
        do not fail, which alone get margins)."""
        out: list[dict[str, float] | BaseException] = []
        for var in variants:
            try:
                out.append(self.margins(var))
            except Exception as e:  # noqa: BLE001 (raised again where it is used)
                out.append(e)
        return out

    def margins_only(self, designs: Sequence[Mapping[str, float]]) -> list[dict]:
        """The loop margins of each design on the nominal plant (no simulation)."""
        return [self.margins({**self.sets, **d}) for d in designs]

    def margins(self, variant: Mapping[str, Any]) -> dict[str, float]:
        """The loop margins of one variant's margin case (its own plant and controller)."""
        built = experiments.build_cases(self.name, variant)
        label = self.experiment.margins_case
        case = next((c for c in built.cases if c.label == label), built.cases[0])
        if self.family == "electric":
            from jointlab.design.electric import tbvc_margins

            return tbvc_margins(case.plant, case.controller,
                                0.5 * _kd_steady(built.params))
        return margins.case_margins(case)


def _variant_key(var: Mapping[str, Any]) -> tuple:
    """A key of a variant's keys and values (``repr``: 0.0 and -0.0 are two keys)."""
    return tuple(sorted((k, repr(v)) for k, v in var.items()))


def _is_metric(k: str, v: Any) -> bool:
    return (k not in ("variant", "diverged", "error", "fast", "claims_hold")
            and not k.startswith("claim_") and isinstance(v, (int, float))
            and not isinstance(v, bool))


def _bounded(exp: Experiment, key: str, default: float, lo: float | None = None,
             hi: float | None = None, log: bool = True) -> tuple[float, float]:
    par = exp.param(key)
    a = default / SPAN if lo is None else lo
    b = default * SPAN if hi is None else hi
    a = max(a, par.lo if not log else max(par.lo, 1e-12))
    b = min(b, par.hi)
    return float(a), float(b)


def make_problem(name: str, sets: Mapping[str, Any], specs_metrics: set[str]) -> Problem:
    """The tuning problem of experiment ``name`` with the fixed ``--set`` keys."""
    exp = experiments.get(name)
    family = family_of(exp)
    params = exp.resolve(dict(sets))  # every key checked; the plant built by the experiment
    keys = [p.name for p in exp.params]
    if family == "hydraulic":
        tuned = ["k_torque", "k_od"] + (["k_pos", "k_vel"] if "k_pos" in keys else [])
    else:
        tuned = ["kp", "ki", "kdt", "kd_ref", "kd_max"]
    fixed = {k: params[k] for k in tuned if k in sets}
    gains: list[Gain] = []
    built = experiments.build_cases(name, sets)
    for k in tuned:
        if k in sets:
            continue
        par = exp.param(k)
        d = float(params[k])
        log = True
        lo = hi = None
        if k == "k_od":
            plant = built.cases[0].plant
            cancel = plant.k_od_cancel() if isinstance(plant, HydraulicPlant) else d
            lo, hi, log = 0.0, 1.5 * max(cancel, d), False
        elif k == "kdt":
            d = d if d > 0 else 1e-3
        elif k == "kd_max":
            need = _kd_needed(params)
            lo, hi = need, max(SPAN * need, d)
        a, b = _bounded(exp, k, d, lo, hi, log)
        gains.append(Gain(k, a, b, log, par.unit, float(min(max(d, a), b))))
    if "k_pos" in keys:
        loops: tuple[str, ...] = ("torque_loop", "position_loop", "input_loop")
    else:
        loops = ("torque_loop",)
    companion = family == "hydraulic" and "k_pos" in keys and name != STIFFNESS_EXPERIMENT \
        and bool(specs_metrics & set(COMPANION_METRICS))
    return Problem(name, family, dict(sets), gains, fixed, loops, companion,
                   dt=float(built.cases[0].plant.dt))


def _kd_needed(params: Mapping[str, Any]) -> float:
    """The k_d [N m s/rad] TBVC asks for to set tau_des at omega_des: max |tau_des| / min
    |omega_des| over the experiment's cases (the cap must not be below it)."""
    taus, ws = _listed(params["tau_des_nm"]), _listed(params["omega_des_rad_s"])
    w = min(abs(x) for x in ws) or 1.0
    return float(max(max(abs(t) for t in taus) / w, 1e-3))


def _kd_steady(params: Mapping[str, Any]) -> float:
    """The smallest k_d [N m s/rad] TBVC holds in steady free motion over the experiment's
    cases: min |tau_des| / max |omega_des|."""
    taus, ws = _listed(params["tau_des_nm"]), _listed(params["omega_des_rad_s"])
    return float(min(abs(t) for t in taus) / max(abs(w) for w in ws))


def _listed(v: Any) -> tuple[float, ...]:
    return tuple(float(x) for x in v) if isinstance(v, tuple) else (float(v),)


def analytic_start(problem: Problem, specs: Sequence[Any]) -> dict[str, float]:
    """A first design on the linear model (hydraulic): K_od at the plant's cancelling value
    (``k_od_cancel``) less 3 %; K_torque at 0.7 of the largest that keeps the torque-loop
    margins; K_pos, K_vel by pole placement on the torque-servoed limb I s^2 + K_vel s +
    K_pos (times the servo DC gain) for the t90 and overshoot bounds, K_pos raised to the
    stiffness bound. Electric: the LLTC defaults, kd_max at the needed k_d x 1.5."""
    start = {g.key: g.start for g in problem.gains}
    by = {s.metric: s for s in specs}
    g_of = {g.key: g for g in problem.gains}
    if problem.family == "electric":
        if "kd_max" in g_of:
            g = g_of["kd_max"]
            start["kd_max"] = g.from_x(g.to_x(g.lo * 1.5))
        return start
    built = experiments.build_cases(problem.name, {**problem.sets, **start})
    case = built.cases[0]
    plant = case.plant
    if not isinstance(plant, HydraulicPlant):
        return start
    if "k_od" in g_of:
        start["k_od"] = g_of["k_od"].from_x(0.97 * plant.k_od_cancel())
    if "k_torque" in g_of:
        start["k_torque"] = _largest_k_torque(problem, start, by, g_of["k_torque"])
    kt = float(start.get("k_torque", problem.fixed_gains.get("k_torque", 90.0)))
    if "k_pos" in g_of and "k_vel" in g_of:
        inertia = plant.inertia_kgm2
        dc = plant.torque_servo_dc_gain(kt)
        zeta = 1.0
        if "overshoot" in by and by["overshoot"].bound > 0:
            ln = math.log(max(by["overshoot"].bound, 1e-4))
            zeta = max(0.7, min(1.0, -ln / math.sqrt(math.pi ** 2 + ln ** 2)) + 0.1)
        kp, kv = start["k_pos"], start["k_vel"]
        if "t90_s" in by:
            wn = 1.2 * _t90_unit(zeta) / max(by["t90_s"].bound, 1e-3)
            kp, kv = inertia * wn ** 2 / dc, 2.0 * zeta * inertia * wn / dc
        if "stiffness_nm_per_rad" in by:
            kp = max(kp, 1.1 * by["stiffness_nm_per_rad"].bound / dc)
        start["k_pos"] = g_of["k_pos"].from_x(g_of["k_pos"].to_x(kp))
        start["k_vel"] = g_of["k_vel"].from_x(g_of["k_vel"].to_x(kv))
    return start


def _t90_unit(zeta: float) -> float:
    """t90 [s] of 1 / (s^2 + 2 zeta s + 1) (omega_n = 1 rad/s), from its step response."""
    from scipy import signal

    t = np.linspace(0.0, 20.0, 20001)
    _, y = signal.step(([1.0], [1.0, 2.0 * zeta, 1.0]), T=t)
    return float(t[np.argmax(y >= 0.9)])


def _largest_k_torque(problem: Problem, start: dict, by: dict, g: Gain) -> float:
    """0.7 x the largest K_torque in g's bounds whose torque loop (as it runs, with the
    sensing delay) meets the margin bounds (bisection in log K_torque on the nominal linear
    loop)."""
    bounds = {k: by[k].bound for k in ("torque_loop_gain_margin_db",
                                       "torque_loop_phase_margin_deg",
                                       "torque_loop_delay_margin_s") if k in by}
    bounds.setdefault("torque_loop_gain_margin_db", 6.0)
    bounds.setdefault("torque_loop_phase_margin_deg", 45.0)

    def ok(k: float) -> bool:
        built = experiments.build_cases(problem.name, {**problem.sets, **start, "k_torque": k})
        m = margins.case_margins(built.cases[0])
        return all(m.get(key, math.inf) >= b for key, b in bounds.items())

    lo, hi = g.to_x(g.lo), g.to_x(g.hi)
    if ok(g.hi):
        return g.from_x(g.to_x(0.7 * g.hi))
    if not ok(g.lo):
        return g.lo
    for _ in range(20):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(g.from_x(mid)) else (lo, mid)
    return g.from_x(g.to_x(0.7 * g.from_x(lo)))


__all__ = ["COMPANION_METRICS", "Gain", "Problem", "STIFFNESS_EXPERIMENT", "analytic_start",
           "family_of", "make_problem"]
