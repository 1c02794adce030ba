"""The design: an analytic start, a constrained global search over the simulated metrics and
margins, the trade-off when the spec cannot be met, and the Monte Carlo check.

The search is ``scipy.optimize.differential_evolution`` over the gains (log scale, bounds
from ``problem.Gain``), started from ``analytic_start`` and evaluated a whole population at
a time through ``batch.run_batch`` (the compiled loops). It maximises the smallest slack of
every spec (``Spec.slack``: the distance inside its bound as a fraction of the bound), over
the nominal plant and, with ``--perturb``, the two corners of the perturbation box (every
key at its low and at its high end; that search starts from the best designs of one on the
nominal plant alone): a design with slack >= 0 meets everything, and the larger the
smallest slack the farther it is from every bound. The Monte Carlo check then
draws ``samples`` plants with ``sweep.sample_variants`` (the same draws ``jointlab sweep
--perturb`` makes) and requires every spec on every draw.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import differential_evolution

from jointlab.design.margins import KEYS as MARGIN_KEYS
from jointlab.design.spec import (
    DEFAULT_DELAY_MARGIN_PERIODS,
    Spec,
    check_names,
    min_slack,
    with_default_margins,
)
from jointlab.errors import JointlabError
from jointlab.sweep import MODEL_KEY, sample_variants
from jointlab.tune.problem import COMPANION_METRICS, Problem, analytic_start, make_problem

#: the objective of a design whose runs fail (diverged, NaN metric): slack -PENALTY
PENALTY = 10.0
#: differential-evolution settings per family: (population per gain, generations)
SEARCH = {"hydraulic": (8, 30), "electric": (5, 12)}
#: stop the search once the smallest slack reaches this (comfortably inside every bound)
ENOUGH_SLACK = 0.3


@dataclass
class Outcome:
    """What ``tune`` gives: the gains, each spec with its achieved value and slack, the
    margins, the robust check, the trade-off of an unreachable spec, the time taken."""

    experiment: str
    plant: str
    gains: dict[str, float]
    units: dict[str, str]
    fixed: dict[str, Any]
    sets: dict[str, Any]
    specs: list[Spec]
    achieved: dict[str, float]
    margins: dict[str, float]
    met: bool
    start: dict[str, float]
    robust: dict | None = None
    tradeoff: str | None = None
    wall_s: float = 0.0
    evaluations: int = 0
    perturb: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """The spec is met nominally and (with --perturb) on every Monte Carlo draw."""
        return self.met and (self.robust is None or bool(self.robust["holds"]))

    def rows(self) -> list[dict]:
        """Each spec: metric, op, bound, achieved, slack, holds, default."""
        return [{**s.as_json(), "achieved": self.achieved.get(s.metric, math.nan),
                 "slack": s.slack(self.achieved.get(s.metric)),
                 "holds": s.holds(self.achieved.get(s.metric))} for s in self.specs]


def _rank(specs: Sequence[Spec], t: tuple) -> tuple[float, int, float]:
    """The order of a seen design ``t`` = (design, score, metrics per corner): its score,
    then (among designs the score's floor ties, e.g. every design misses a spec by more
    than ``PENALTY``) fewer requirements that could not be evaluated (NaN, missing), then
    the unclamped smallest slack on the nominal plant."""
    nominal = t[2][0]
    unevaluated = sum(not isinstance(v := nominal.get(s.metric), int | float)
                      or math.isnan(v) for s in specs)
    raw = min_slack(specs, nominal)
    return t[1], -unevaluated, raw if not math.isnan(raw) else -math.inf


def _score(specs: Sequence[Spec], ms: Sequence[dict]) -> float:
    """The smallest slack over the specs and the perturbations (-PENALTY at worst)."""
    s = min(min_slack(specs, m) for m in ms)
    return max(s, -PENALTY) if not math.isnan(s) else -PENALTY


#: draws of a model file's fit (``--perturb model=K``) that stand in for the box's corners:
#: the fit's errors are correlated, so its "corners" are draws from the covariance
MODEL_CORNER_DRAWS = 4


def _corners(problem: Problem, perturb: Mapping[str, float]) -> list[dict[str, float]]:
    """Nominal, and every perturbed key at its low end and at its high end together (with
    ``model=K``: each of those with ``MODEL_CORNER_DRAWS`` draws of the file's fit)."""
    if not perturb:
        return [{}]
    params = problem.experiment.resolve(problem.sets)
    box = {k: f for k, f in perturb.items() if k != MODEL_KEY}
    lo = {k: float(params[k]) * (1.0 - f) for k, f in box.items()}
    hi = {k: float(params[k]) * (1.0 + f) for k, f in box.items()}
    corners: list[dict[str, float]] = [{}, lo, hi] if box else [{}]
    spread = perturb.get(MODEL_KEY)
    if spread is not None:
        if "model_draw" not in params:
            raise JointlabError(f"--perturb {MODEL_KEY}={spread:g} draws a model file's "
                                "parameters: it needs --set plant=FILE.json")
        corners += [{**c, "model_draw": d, "model_spread": float(spread)}
                    for c in corners[1:] or [{}] for d in range(1, MODEL_CORNER_DRAWS + 1)]
    return corners


def _search(problem: Problem, objective, init: np.ndarray, seed: int,
            enough: float | None, gens: int) -> None:
    """differential_evolution of ``objective(designs) -> scores`` (to maximise) from the
    population ``init`` (optimiser coordinates, one row a design), ``gens`` generations."""
    bounds = [(g.to_x(g.lo), g.to_x(g.hi)) for g in problem.gains]

    def f(x: np.ndarray) -> np.ndarray:
        designs = [problem.gains_of(x[:, j]) for j in range(x.shape[1])]
        return -np.asarray(objective(designs), dtype=float)

    def stop(intermediate_result) -> bool:
        return enough is not None and -float(intermediate_result.fun) >= enough

    differential_evolution(f, bounds, init=init, maxiter=gens, seed=seed, vectorized=True,
                           updating="deferred", polish=False, tol=1e-3, callback=stop)


def _population(problem: Problem, specs: Sequence[Spec], start: dict[str, float],
                seed: int) -> np.ndarray:
    """The first population: the analytic start and the best of 4x as many Sobol points by
    their loop margins alone (no simulation; the margin slack counted up to 0.2), so that
    the search begins among designs whose loops are sound."""
    from scipy.stats import qmc

    per, _ = SEARCH[problem.family]
    n = max(per * len(problem.gains), 8)
    lo = np.array([g.to_x(g.lo) for g in problem.gains])
    hi = np.array([g.to_x(g.hi) for g in problem.gains])
    m = int(math.ceil(math.log2(4 * n)))
    pts = lo + qmc.Sobol(len(lo), seed=seed).random_base2(m) * (hi - lo)
    loop_specs = [s for s in specs if s.metric in MARGIN_KEYS]
    if loop_specs:
        ms = problem.margins_only([problem.gains_of(x) for x in pts])
        score = np.array([min(min_slack(loop_specs, m), 0.2) for m in ms])
        pts = pts[np.argsort(-score, kind="stable")]
    x0 = np.clip([g.to_x(start[g.key]) for g in problem.gains], lo, hi)
    return np.vstack([x0, pts[:n - 1]])


def tune(name: str, user_specs: Sequence[Spec], sets: Mapping[str, Any] | None = None,
         perturb: Mapping[str, float] | None = None, samples: int = 64, seed: int = 0,
         generations: int | None = None) -> Outcome:
    """Design the gains of experiment ``name`` for ``user_specs`` (plus the default margins)
    with the ``--set`` keys ``sets`` held; with ``perturb`` ({key: fraction}), robust over
    it and checked on ``samples`` Monte Carlo draws (seed ``seed``). ``generations``: of
    each search (default ``SEARCH``'s for the family)."""
    t0 = time.perf_counter()
    sets = dict(sets or {})
    perturb = dict(perturb or {})
    if not user_specs:
        raise JointlabError("give at least one --spec METRIC<=BOUND or METRIC>=BOUND")
    problem = make_problem(name, sets, {s.metric for s in user_specs})
    if not problem.gains:
        raise JointlabError(f"every gain of {name} is fixed with --set; leave at least one "
                            f"of {', '.join(problem.fixed_gains)} free")
    defaults = {g.key: g.start for g in problem.gains}
    ref = problem.evaluate([defaults])[0][0]
    # a delay margin of DEFAULT_DELAY_MARGIN_PERIODS periods where the loop model gives one
    dm = DEFAULT_DELAY_MARGIN_PERIODS * problem.dt if all(
        f"{loop}_delay_margin_s" in ref for loop in problem.loops) else None
    specs = with_default_margins(user_specs, problem.loops, dm)
    draws = sample_variants(name, perturb, samples, seed, sets) if perturb else []
    names = set(ref) | set(MARGIN_KEYS)
    if problem.family == "hydraulic" and "position_loop" in problem.loops:
        names |= set(COMPANION_METRICS)
    check_names(specs, {n for n in names if not _nan_loop(ref, n)}, name)
    start = analytic_start(problem, specs)
    corners = _corners(problem, perturb)
    seen: list[tuple[dict, float, list[dict]]] = []  # design, score, metrics per corner

    def objective(designs: list[dict]) -> list[float]:
        out = []
        for d, ms in zip(designs, problem.evaluate(designs, corners), strict=True):
            out.append(_score(specs, ms))
            seen.append((d, out[-1], ms))
        return out

    gens = SEARCH[problem.family][1] if generations is None else int(generations)
    init = _population(problem, specs, start, seed)
    if len(corners) > 1:  # first on the nominal plant alone (a third of the cost) ...
        nominal_seen: list[tuple[dict, float]] = []

        def nominal_objective(designs: list[dict]) -> list[float]:
            out = [_score(specs, ms) for ms in problem.evaluate(designs)]
            nominal_seen.extend(zip(designs, out, strict=True))
            return out

        _search(problem, nominal_objective, init, seed, ENOUGH_SLACK, gens)
        ranked = sorted(nominal_seen, key=lambda t: -t[1])[:len(init)]
        init = np.array([[g.to_x(d[g.key]) for g in problem.gains] for d, _ in ranked])
    # ... then over the corners of the perturbation box, from the best nominal designs
    _search(problem, objective, init, seed, ENOUGH_SLACK, gens)
    best = max(seen, key=lambda t: _rank(specs, t))
    tradeoff = None
    if min_slack(specs, best[2][0]) < 0.0:  # not met on the nominal plant
        tradeoff, found = _tradeoff(problem, specs, corners, best, seed, gens, seen)
        if found is not None:  # the second search met every spec after all
            best, tradeoff = found, None
    gains = best[0]
    nominal = best[2][0]
    met = min_slack(specs, nominal) >= 0.0
    robust = _robust(problem, specs, gains, draws) if draws else None
    params = problem.experiment.resolve(sets)
    return Outcome(name, str(params.get("plant", "")), gains,
                   {g.key: g.unit for g in problem.gains}, problem.fixed_gains, sets, specs,
                   {s.metric: nominal.get(s.metric, math.nan) for s in specs},
                   {k: nominal[k] for k in MARGIN_KEYS if k in nominal
                    and not _nan_loop(nominal, k)}, met, start, robust,
                   tradeoff, time.perf_counter() - t0, problem.evaluations, perturb)


def _nan_loop(m: dict, name: str) -> bool:
    """A margin of a loop the stack does not have (NaN: e.g. no position loop)."""
    return name in MARGIN_KEYS and name in m and isinstance(m[name], float) \
        and math.isnan(m[name])


def _fmt_gains(g: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in g.items())


def _worst_spec(specs: list[Spec], nominal: dict, seen: Sequence[tuple]) -> Spec:
    """The spec to trade: among the designs seen that keep every default margin, the user's
    spec the best of them misses most (the margins are not for trading); without such a
    design, the spec the best design (``nominal``: its metrics) misses most."""
    user = [s for s in specs if not s.default]
    defaults = [s for s in specs if s.default]
    sound = [t for t in seen if _score(defaults, t[2]) >= 0.0]
    if user and sound:
        ref = max(sound, key=lambda t: _score(user, t[2]))[2][0]
        return min(user, key=lambda s: s.slack(ref.get(s.metric)))
    return min(specs, key=lambda s: s.slack(nominal.get(s.metric)))


def _tradeoff(problem: Problem, specs: list[Spec], corners: list[dict], best: tuple,
              seed: int, gens: int, seen_before: Sequence[tuple] = ()
              ) -> tuple[str, tuple | None]:
    """The closest achievable trade-off for the spec the best design misses most (the user's
    specs first: a default margin the best design misses is the price of the user's spec,
    not the spec to trade): the best value of that metric among designs that meet every
    other spec (a second search from the best design). Returns (the sentence, a design
    meeting every spec if it found one)."""
    gains, _, ms0 = best
    nominal = ms0[0]
    worst = _worst_spec(specs, nominal, seen_before)
    others = [s for s in specs if s is not worst]
    seen: list[tuple[dict, float, list[dict]]] = []

    def objective(designs: list[dict]) -> list[float]:
        out = []
        for d, ms in zip(designs, problem.evaluate(designs, corners), strict=True):
            rest = _score(others, ms) if others else 0.0
            out.append(_score([worst], ms) if rest >= 0.0 else -2 * PENALTY + rest)
            seen.append((d, _score(specs, ms), ms))
        return out

    init = _population(problem, specs, gains, seed + 1)
    _search(problem, objective, init, seed + 1, None, gens)
    full = max(seen, key=lambda t: _rank(specs, t))
    if full[1] >= 0.0:
        return "", full
    # every design evaluated counts, the first search's too (its t90 may be the better)
    feasible = [t for t in [*seen_before, *seen] if _score(others, t[2]) >= 0.0]
    cond = " and ".join(str(s) for s in others if not s.default)
    cond = f"{cond} and the margins" if cond else "the margins"
    if not feasible:
        best_of = _best_value(worst, [*seen_before, *seen])
        if best_of is None:
            return (f"{worst} is not reachable, and no design found meets {cond} either; "
                    f"no design found gave a finite {worst.metric} (it could not be "
                    "evaluated: e.g. the loop is unstable or the response never gets "
                    "there in the run)"), None
        value, d = best_of
        return (f"{worst} is not reachable, and no design found meets {cond} either; best "
                f"{worst.metric} {value:.4g} at {_fmt_gains(d)}"), None
    best_of = _best_value(worst, feasible)
    if best_of is None:
        return (f"{worst} is not reachable with {cond}: no design that meets {cond} gave a "
                f"finite {worst.metric} (it could not be evaluated)"), None
    value, d = best_of
    return (f"{worst} is not reachable with {cond}: best {worst.metric} "
            f"{value:.4g} at {_fmt_gains(d)}"), None


def _best_value(spec: Spec, seen: Sequence[tuple]) -> tuple[float, dict] | None:
    """Among the designs ``seen`` that give a finite value of ``spec``'s metric on the
    nominal plant, the one that meets ``spec`` best (its score over the corners, then its
    nominal slack): (that nominal value, the design); None if no design gives one."""
    vals = [t for t in seen
            if isinstance(v := t[2][0].get(spec.metric), int | float) and math.isfinite(v)]
    if not vals:
        return None
    t = max(vals, key=lambda t: (_score([spec], t[2]), spec.slack(t[2][0][spec.metric])))
    return float(t[2][0][spec.metric]), t[0]


def _robust(problem: Problem, specs: list[Spec], gains: dict, draws: list[dict]) -> dict:
    """Every spec on every Monte Carlo draw: the worst value, how many draws hold."""
    ms = problem.evaluate([gains], draws)[0]
    per = []
    for s in specs:
        vals = [m.get(s.metric, math.nan) for m in ms]
        holds = [s.holds(v) for v in vals]
        slacks = [s.slack(v) for v in vals]
        i = int(np.argmin(slacks))
        per.append({"metric": s.metric, "op": s.op, "bound": s.bound, "worst": vals[i],
                    "worst_draw": {k: round(v, 6) for k, v in draws[i].items()},
                    "holds_in": int(sum(holds)), "samples": len(ms)})
    return {"samples": len(ms), "holds": all(p["holds_in"] == p["samples"] for p in per),
            "all_hold_in": int(sum(min_slack(specs, m) >= 0.0 for m in ms)), "specs": per}


__all__ = ["ENOUGH_SLACK", "Outcome", "PENALTY", "SEARCH", "tune"]
