"""Experiments as data: parameters, cases to simulate, metrics, plots and the paper's claims."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from jointlab.errors import JointlabError
from jointlab.log import Log
from jointlab.params import Param, naming_problem, unknown_key
from jointlab.signals import Start

#: the papers an experiment's ``paper`` names (their titles as the seed texts give them; the
#: texts give no authors)
PAPER_TITLES = {
    "000": "Compliant Control of a Hydraulic Humanoid Joint",
    "001": "Torque-Based Velocity Control for Safe Human-Humanoid Interaction",
}
#: the seed of a run's sensor noise (one key for every experiment with one noise draw)
NOISE_SEED = Param("seed", 0, "random seed (sensor noise) [-]", 0, 2**31 - 1, kind="int")


@dataclass(frozen=True)
class Case:
    """One simulation: a built plant and controller, a reference, a disturbance, a duration [s],
    an initial state (tau None = the torque that holds the limb) and a seed."""

    label: str
    plant: Any
    controller: Any
    reference: Any
    duration: float
    disturbance: Any = None
    x0: Start | None = None
    seed: int | None = None
    control_period: float | None = None


@dataclass(frozen=True)
class Claim:
    """A claim of a paper on one metric: ours must lie in [lo, hi]. ``why``: the stated
    physical reason it is known not to hold here (with the evidence's place), shown beside
    the claim wherever it does not hold; empty where it is not known to fail."""

    metric: str
    text: str  # the paper's words
    paper_value: float | None
    lo: float = -math.inf
    hi: float = math.inf
    why: str = ""

    def holds(self, value: float | None) -> bool:
        """Whether ``value`` (None: no such metric) is finite and within the bounds."""
        return value is not None and math.isfinite(value) and self.lo <= value <= self.hi

    def bounds(self) -> str:
        if math.isinf(self.lo):
            return f"<= {self.hi:g}"
        if math.isinf(self.hi):
            return f">= {self.lo:g}"
        return f"[{self.lo:g}, {self.hi:g}]"


@dataclass(frozen=True)
class Experiment:
    """A paper figure as data.

    build(params) -> cases; metrics(params, logs) -> {name: float} (logs by case label);
    plot(params, logs, metrics, out_dir, name) -> PNG paths (name: the experiment's, or a
    variant of it, for the file names and titles). ``claims`` are checked by the report.

    ``params`` are every key the experiment takes: exactly those its build, metrics and plot
    read. ``plant_options`` names the keys among them that are options of the plant
    (``PlantSpec.options``, which declares them): a resolved params dict holds only those the
    chosen plant takes, and setting one the chosen plant does not take is an error.
    ``margins_case``: the label of the case whose own plant and controller give the loop
    margins (``jointlab.design.margins.case_margins``), added after the metrics; None: no margins.
    """

    name: str
    title: str
    paper: str  # "000" or "001"
    figure: str
    params: tuple[Param, ...]
    build: Callable[[dict], list[Case]]
    metrics: Callable[[dict, dict[str, Log]], dict[str, float]]
    plot: Callable[[dict, dict[str, Log], dict, Path, str], list[Path]] | None = None
    claims: tuple[Claim, ...] = ()
    description: str = ""
    extra: dict = field(default_factory=dict)
    plant_options: tuple[str, ...] = ()
    margins_case: str | None = None

    def __post_init__(self) -> None:
        names = [p.name for p in self.params]
        if len(set(names)) != len(names):
            raise ValueError(f"{self.name}: a key is declared twice in {names}")
        broken = [w for w in map(naming_problem, self.params) if w]
        if broken:  # the rule: jointlab.params.GAIN_KEYS
            raise ValueError(f"{self.name}: {'; '.join(broken)}")
        missing = sorted(set(self.plant_options) - set(names))
        if missing or (self.plant_options and "plant" not in names):
            raise ValueError(f"{self.name}: plant options need a 'plant' key and a Param "
                             f"each (missing: {missing})")

    def claim(self, metric: str) -> Claim:
        """The claim judged on ``metric`` (for the figures that draw its bounds)."""
        for c in self.claims:
            if c.metric == metric:
                return c
        raise KeyError(f"{self.name} has no claim on {metric!r}")

    def param(self, name: str) -> Param:
        """The key ``name``; unknown keys raise listing the valid ones."""
        for p in self.params:
            if p.name == name:
                return p
        raise unknown_key(name, self.name, [p.name for p in self.params])

    def resolve(self, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Defaults updated by overrides, each checked; unknown keys raise listing valid ones,
        and so does a plant option the chosen plant does not take. The plant options the
        chosen plant does not take are left out of the result."""
        overrides = overrides or {}
        values = {p.name: p.default for p in self.params}
        for k, v in overrides.items():
            values[k] = self.param(k).parse(v)
        if self.plant_options:
            from jointlab.plants import plant_spec

            plant = values["plant"]
            spec = plant_spec(plant)
            takes = spec.option_names
            offered = [k for k in self.plant_options if k in takes]
            for k in self.plant_options:
                if k in takes:
                    own, listed = spec.option(k), self.param(k)
                    if own is not listed and own != listed:  # this plant's own range rules
                        values[k] = own.parse(overrides[k]) if k in overrides else own.default
                    continue
                if k in overrides:
                    raise JointlabError(
                        f"{k} is not an option of plant {plant!r}; {self.name} with this "
                        f"plant takes the plant options: {', '.join(offered) or 'none'}")
                del values[k]
        return values
