"""Plant registry: every joint model behind the one ``Plant`` interface."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from jointlab.errors import JointlabError
from jointlab.params import Param, did_you_mean
from jointlab.plants.base import Plant
from jointlab.plants.identified import FILE_OPTIONS, file_spec, is_model_file


@dataclass(frozen=True)
class PlantSpec:
    """A registered plant: its factory, actuator family and the options it accepts.

    ``factory(**options)`` builds a fresh plant. ``options`` declares each option as a
    ``Param`` (default, doc, the one definition of its range): ``*_scale`` keys are factors
    [-] on a physical parameter (their meaning is in the plant's docs); others (e.g.
    ``valve_ratio``) set a named parameter. Experiments offer these keys as ``--set`` keys.
    """

    name: str
    family: str  # "hydraulic" or "electric": which controllers and experiments fit it
    factory: Callable[..., Plant]
    options: tuple[Param, ...]
    doc: str

    @property
    def option_names(self) -> tuple[str, ...]:
        """The option keys, in declaration order."""
        return tuple(o.name for o in self.options)

    def option(self, name: str) -> Param:
        """The option ``name``; unknown ones raise a JointlabError listing the valid ones."""
        for o in self.options:
            if o.name == name:
                return o
        raise JointlabError(f"plant {self.name!r} has no option {name!r}; "
                            f"valid: {', '.join(self.option_names) or 'none'}")


PLANTS: dict[str, PlantSpec] = {}


def register_plant(spec: PlantSpec) -> PlantSpec:
    """Add a plant to the registry (name must be new)."""
    if spec.name in PLANTS:
        raise ValueError(f"plant {spec.name!r} is already registered")
    PLANTS[spec.name] = spec
    return spec


def plant_names(family: str | None = None) -> list[str]:
    """Registered plant names, optionally of one family."""
    return [n for n, s in PLANTS.items() if family is None or s.family == family]


class PlantChoices(tuple):
    """The registered plant names of a family (a tuple of them) that also contain every
    model file of that family: ``"model.json" in choices`` reads and checks the file (a bad
    one raises its one-line error). ``also`` says so in a key's allowed values."""

    family: str = ""
    also = "or a model file FILE.json (jointlab identify --save)"

    def __contains__(self, name: object) -> bool:
        if tuple.__contains__(self, name):
            return True
        if not (isinstance(name, str) and is_model_file(name)):
            return False
        spec = plant_spec(name)
        if spec.family != self.family:
            raise JointlabError(f"plant file {name!r} is a {spec.family} joint; this key "
                                f"takes {self.family} plants")
        return True


def plant_choices(family: str) -> PlantChoices:
    """``PlantChoices`` of ``family`` (a ``Param``'s choices for a plant key)."""
    c = PlantChoices(plant_names(family))
    c.family = family
    return c


def plant_spec(name: str) -> PlantSpec:
    """The registered plant ``name`` or the model file ``name`` (``*.json``); unknown names
    raise a JointlabError listing the available ones."""
    spec = PLANTS.get(name)
    if spec is not None:
        return spec
    if is_model_file(name):
        return file_spec(name)
    raise JointlabError(f"unknown plant {name!r}{did_you_mean(name, PLANTS)}; available: "
                        f"{', '.join(sorted(PLANTS))}, or "
                        "a model file FILE.json (jointlab identify --save)")


def option_params(family: str, names: tuple[str, ...]) -> tuple[Param, ...]:
    """The ``Param`` of each option ``names`` as the first plant of ``family`` that takes it
    declares it (what an experiment of that family offers as ``--set`` keys)."""
    out = []
    for n in names:
        spec = next((s for s in PLANTS.values() if s.family == family and n in s.option_names),
                    None)
        if spec is not None:
            out.append(spec.option(n))
            continue
        own = [o for o in FILE_OPTIONS.get(family, ()) if o.name == n]
        if not own:
            raise ValueError(f"no {family} plant takes the option {n!r}")
        out.append(own[0])
    return tuple(out)


def make_plant(name: str, **options: float | str) -> Plant:
    """Build plant ``name`` (registered, or a model file ``*.json``); unknown names or option
    keys raise a JointlabError listing the valid ones."""
    spec = plant_spec(name)
    bad = sorted(set(options) - set(spec.option_names))
    if bad:
        spec.option(bad[0])  # raises naming the valid ones
    return spec.factory(**options)


def _register_builtin() -> None:
    from jointlab.convergence import SUBSTEP_OPTION
    from jointlab.plants.hydraulic_paper import (
        CONTACT_SUBSTEPS,
        SCALE_OPTIONS,
        VALVE_RATIO_OPTION,
        HydraulicPaper,
        HydraulicPaperLinear,
        HydraulicPaperParams,
    )
    from jointlab.sensing import SENSING_OPTION, choose

    hyd_options = (*SCALE_OPTIONS, VALVE_RATIO_OPTION, SENSING_OPTION)

    paper = HydraulicPaperParams.from_paper()

    def _params(valve_ratio: float | None = None, sensing: str = "realistic",
                **scales: float) -> HydraulicPaperParams:
        return _params_cached(valve_ratio, sensing, tuple(sorted(scales.items())))

    @lru_cache(maxsize=256)  # the record is frozen: cases of one variant share it
    def _params_cached(valve_ratio: float | None, sensing: str,
                       scales: tuple) -> HydraulicPaperParams:
        from dataclasses import replace

        p = paper
        if valve_ratio is not None:
            p = replace(p, valve_ratio=float(valve_ratio))
        if sensing != "realistic":
            p = replace(p, sensing=choose(sensing, p.sensing))
        return p.scaled(**dict(scales))

    def _paper(substep_scale: int = 1, **o: Any) -> Plant:
        plant = HydraulicPaper(_params(**o))
        if substep_scale != 1:  # the hard-stop contact's sub-steps (the free map is exact)
            plant.n_sub = CONTACT_SUBSTEPS * int(SUBSTEP_OPTION.parse(substep_scale))
        return plant

    def _paper_lin(**o: Any) -> Plant:
        return HydraulicPaperLinear(_params(**o))

    register_plant(PlantSpec("hydraulic-paper", "hydraulic", _paper,
                             (*hyd_options, SUBSTEP_OPTION),
                             "paper's identified actuator dynamics, full range, hard stop"))
    register_plant(PlantSpec("hydraulic-paper-linear", "hydraulic", _paper_lin, hyd_options,
                             "paper's printed A, B exactly, about theta = 0.5 rad"))
    # Further plants register themselves from their own modules, imported here.
    import importlib

    for mod in ("jointlab.plants.hydraulic_physical", "jointlab.plants.electric"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:  # module not written yet
            if e.name != mod:
                raise


_register_builtin()

__all__ = ["PLANTS", "Plant", "PlantChoices", "PlantSpec", "make_plant", "option_params",
           "plant_choices", "plant_names", "plant_spec", "register_plant"]
