"""The experiment registry and its one runner."""

from __future__ import annotations

import importlib
import json
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from jointlab.errors import JointlabError, json_safe, shown
from jointlab.files import write_text
from jointlab.params import did_you_mean

if TYPE_CHECKING:
    from jointlab.experiments.spec import Case, Claim, Experiment, Param
    from jointlab.log import Log
    from jointlab.simulate import MAX_STEPS

#: names this package re-exports from heavier modules, imported on first use, so that
#: ``jointlab.experiments.catalog`` (``jointlab list``) imports neither numpy nor the
#: simulator: ``{name: module}``
_LAZY = {"Case": "jointlab.experiments.spec", "Claim": "jointlab.experiments.spec",
         "Experiment": "jointlab.experiments.spec", "Param": "jointlab.experiments.spec",
         "MAX_STEPS": "jointlab.simulate"}


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(mod), name)


EXPERIMENTS: dict[str, Experiment] = {}

#: modules that define experiments (each calls ``register``); missing ones are skipped.
MODULES = (
    "jointlab.experiments.hydraulic",
    "jointlab.experiments.hydraulic_position",
    "jointlab.experiments.hydraulic_bode",
    "jointlab.experiments.tbvc",
    "jointlab.experiments.ident",
    "jointlab.experiments.ident_electric",
    "jointlab.experiments.limbs",
    "jointlab.experiments.limbs_leg",
    "jointlab.experiments.limbs_arm",
)


#: the module that registered each experiment (the registry's order is MODULES' order)
_MODULE_OF: dict[str, str] = {}


def register(exp: Experiment) -> Experiment:
    """Add an experiment (name must be new)."""
    if exp.name in EXPERIMENTS:
        raise ValueError(f"experiment {exp.name!r} already registered")
    EXPERIMENTS[exp.name] = exp
    _MODULE_OF[exp.name] = sys._getframe(1).f_globals.get("__name__", "")
    return exp


_loaded = False


def _load() -> None:
    """Import every experiment module once (they register themselves)."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    for mod in MODULES:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:
                raise
    # one order whichever module a caller imported first (MODULES', then any registered
    # at run time, each module's in its own order)
    rank = {m: i for i, m in enumerate(MODULES)}
    order = sorted(EXPERIMENTS, key=lambda n: rank.get(_MODULE_OF.get(n, ""), len(rank)))
    items = [(n, EXPERIMENTS[n]) for n in order]
    EXPERIMENTS.clear()
    EXPERIMENTS.update(items)


def get(name: str) -> Experiment:
    """The experiment ``name``; unknown names raise listing the available ones (a name
    neither registered nor in the catalog is refused without importing the experiment
    modules: ``catalog.json`` lists every experiment they register)."""
    if not _loaded and name not in EXPERIMENTS:
        from jointlab.experiments import catalog

        if catalog.usable() and name not in catalog.names():
            known = sorted({*catalog.names(), *EXPERIMENTS})
            raise JointlabError(f"unknown experiment {name!r}{did_you_mean(name, known)}; "
                                f"available: {', '.join(known)}")
    _load()
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise JointlabError(f"unknown experiment {name!r}{did_you_mean(name, EXPERIMENTS)}; "
                            f"available: {', '.join(sorted(EXPERIMENTS))}") from None


def names() -> list[str]:
    """Registered experiment names in registry order."""
    _load()
    return list(EXPERIMENTS)


@dataclass
class Result:
    """What one run gives: parameters, metrics (SI units in names), artifacts, logs, claims."""

    experiment: str
    params: dict[str, Any]
    metrics: dict[str, float]
    artifacts: list[str] = field(default_factory=list)
    logs: dict[str, Log] = field(default_factory=dict)
    claims: list[dict] = field(default_factory=list)
    wall_s: float = 0.0

    def to_json(self) -> dict:
        return json_safe({"experiment": self.experiment, "params": self.params,
                          "metrics": self.metrics, "artifacts": self.artifacts,
                          "claims": self.claims})


@dataclass(frozen=True)
class Built:
    """An experiment, its resolved parameters (exactly its keys) and the cases they give:
    what every runner (CLI run, batch, sweeps, one-by-one check, robot) starts from."""

    experiment: Experiment
    params: dict[str, Any]
    cases: list[Case]

    @property
    def name(self) -> str:
        """The experiment's name."""
        return self.experiment.name

    def metrics(self, logs: dict[str, Log]) -> dict[str, float]:
        """The experiment's metrics of these logs (by case label), then the loop margins of
        its ``margins_case`` (its plant and controller; none inside ``margins.disabled()``)."""
        from jointlab.design import margins

        m = self.experiment.metrics(self.params, logs)
        label = self.experiment.margins_case
        if label is not None and margins.enabled():
            case = next(c for c in self.cases if c.label == label)
            m.update(margins.case_margins(case))
        return m

    def claims(self, metrics: dict[str, float]) -> list[dict]:
        """Each claim with our value and whether it holds."""
        return check_claims(self.experiment, self.params, metrics)

    def plot(self, logs: dict[str, Log], metrics: dict[str, float], out_dir: Path
             ) -> list[Path]:
        """The experiment's figures in ``out_dir`` (none if it has no plot)."""
        if self.experiment.plot is None:
            return []
        return self.experiment.plot(self.params, logs, metrics, out_dir, self.name)


def run_steps(cases: list[Case]) -> float:
    """Plant steps [-] the cases take together (inf if a duration is not finite)."""
    from jointlab.simulate import plant_steps

    return float(sum(plant_steps(c.plant, c.duration) for c in cases))


def build_cases(name: str, overrides: Mapping[str, Any] | None = None) -> Built:
    """Experiment ``name`` with ``--set`` overrides resolved and its cases built: the one
    case builder. A bad key or value raises a JointlabError naming the valid ones, and so
    does a run longer than ``MAX_STEPS`` plant steps (all cases together), naming the keys
    that make it so: checked here, before anything runs."""
    from jointlab.simulate import MAX_STEPS

    exp = get(name)
    params = exp.resolve(overrides)
    cases = exp.build(params)
    steps = run_steps(cases)
    if not steps <= MAX_STEPS:
        raise JointlabError(_too_long(exp, dict(overrides or {}), params, cases, steps))
    return Built(exp, params, cases)


def _value(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, tuple):
        return shown(",".join(repr(x) for x in v)).strip("'")
    return shown(str(v)).strip("'")


def _too_long(exp: Experiment, overrides: dict, params: dict, cases: list[Case],
              steps: float) -> str:
    """The message for a run over MAX_STEPS: its size, the limit and the keys that cause it
    (each override that, put back to its default, brings the run under the limit)."""
    from jointlab.simulate import MAX_STEPS

    dt = cases[0].plant.dt
    secs = sum(float(c.duration) for c in cases)
    culprits = []
    for k in overrides:
        rest = {j: v for j, v in overrides.items() if j != k}
        try:
            if run_steps(exp.build(exp.resolve(rest))) <= MAX_STEPS:
                culprits.append(k)
        except JointlabError:
            continue
    keys = culprits or list(overrides)
    why = ("; set by " + ", ".join(f"{k}={_value(params.get(k, overrides[k]))}" for k in keys)
           if keys else "")
    return (f"{exp.name}: {len(cases)} case(s) would simulate {secs:.4g} s ({steps:.3g} "
            f"plant steps); a run is limited to {MAX_STEPS} steps ({MAX_STEPS * dt:g} s at "
            f"{1 / dt:g} Hz){why}")


def simulate_case(case: Case) -> Log:
    """Simulate one case (a limb plant in the limb loop)."""
    if getattr(case.plant, "family", "") == "limb":
        from jointlab.limbs.loop import simulate_limb

        return simulate_limb(case.plant, case.controller, case.reference, case.duration,
                             disturbance=case.disturbance, x0=case.x0, seed=case.seed,
                             control_period=case.control_period, meta={"case": case.label})
    from jointlab.simulate import simulate

    return simulate(case.plant, case.controller, case.reference, case.duration,
                    disturbance=case.disturbance, x0=case.x0, seed=case.seed,
                    control_period=case.control_period, meta={"case": case.label})


def check_claims(exp: Experiment, params: dict, metrics: dict) -> list[dict]:
    """Each claim with our value, whether it holds, and the metric's sensor floor (its
    ``<metric>_floor`` companion, None if it has none) with whether our value is at it
    (``metrics.at_floor``: the sensor cannot tell the value from a reading of nothing)."""
    from jointlab.experiments.metrics import at_floor

    out = []
    for c in exp.claims:
        v = metrics.get(c.metric)
        floor = metrics.get(f"{c.metric}_floor")
        out.append({"experiment": exp.name, "metric": c.metric, "paper": c.text,
                    "paper_value": c.paper_value, "ours": v, "bounds": c.bounds(),
                    "holds": bool(v is not None and c.holds(v)), "floor": floor,
                    "at_floor": at_floor(v, floor), "why": c.why})
    return out


def run_built(built: Built, out_dir: str | Path | None = None, plots: bool = True) -> Result:
    """Simulate the built cases, compute metrics and claims; write logs, plots and metrics
    to ``out_dir`` when given."""
    from jointlab.log import meta_path

    t0 = time.perf_counter()
    logs = {c.label: simulate_case(c) for c in built.cases}
    metrics = built.metrics(logs)
    res = Result(built.name, built.params, metrics, logs=logs)
    res.claims = built.claims(metrics)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        for label, lg in logs.items():
            p = lg.to_csv(out / f"{built.name}_{label}.csv")
            res.artifacts += [str(p), str(meta_path(p))]
        if plots and built.experiment.plot is not None:
            from jointlab.figures import svg_path, use_agg

            use_agg()
            for p in built.plot(logs, metrics, out):
                res.artifacts += [str(p)] + ([str(svg_path(p))] if svg_path(p).is_file()
                                             else [])
        write_text(out / f"{built.name}_metrics.json", json.dumps(res.to_json(), indent=2))
    res.wall_s = time.perf_counter() - t0
    return res


def run_experiment(name: str, overrides: Mapping[str, Any] | None = None,
                   out_dir: str | Path | None = None, plots: bool = True) -> Result:
    """Run experiment ``name`` with ``--set`` overrides (``build_cases`` + ``run_built``);
    write logs, plots and metrics to ``out_dir`` when given."""
    t0 = time.perf_counter()
    res = run_built(build_cases(name, overrides), out_dir, plots)
    res.wall_s = time.perf_counter() - t0
    return res


__all__ = ["EXPERIMENTS", "Built", "Case", "Claim", "Experiment", "Param", "Result",
           "MAX_STEPS", "build_cases", "check_claims", "get", "names", "register", "run_built",
           "run_experiment", "run_steps", "simulate_case"]
