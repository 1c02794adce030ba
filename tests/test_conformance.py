"""Every registered plant and every experiment's controller against the interface rules."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from jointlab import experiments
from jointlab.conformance import ConformanceError, check_controller, check_plant
from jointlab.control import HydraulicTorqueServo
from jointlab.plants import PLANTS, PlantSpec, plant_names, register_plant
from jointlab.plants.hydraulic_paper import HydraulicPaper
from jointlab.signals import Command


@pytest.mark.parametrize("name", plant_names())
def test_every_registered_plant_conforms(name):
    check_plant(name)


def _controllers():
    seen = {}
    for name in experiments.names():
        for c in experiments.build_cases(name).cases:
            seen.setdefault(repr(c.controller),
                            (f"{name}/{c.label}", c.controller))
    return sorted(seen.values(), key=lambda x: x[0])


@pytest.mark.parametrize("label,ctrl", _controllers(), ids=lambda x: x if isinstance(x, str)
                         else "")
def test_every_experiments_controller_conforms(label, ctrl):
    check_controller(ctrl)


@dataclass
class _Leaky:
    """A controller whose reset forgets part of its state (a counter)."""

    inner: HydraulicTorqueServo = field(default_factory=lambda: HydraulicTorqueServo(90.0))
    n: int = 0

    def reset(self) -> None:
        self.inner.reset()

    def step(self, meas, ref) -> Command:
        self.n += 1
        c = self.inner.step(meas, ref)
        return Command(c.u + self.n, c.tau_des)


def test_a_controller_whose_reset_leaks_state_is_caught():
    with pytest.raises(ConformanceError, match="reset"):
        check_controller(_Leaky())


class _NoUnit(HydraulicPaper):
    command_name = "valve command"


class _WrongFamily(HydraulicPaper):
    family = "electric"


@pytest.mark.parametrize("cls,match", [(_NoUnit, "unit"), (_WrongFamily, "family")])
def test_a_plant_breaking_the_rules_is_caught(cls, match):
    name = f"test-{cls.__name__}"
    register_plant(PlantSpec(name, "hydraulic", lambda: cls(), (), "test"))
    try:
        with pytest.raises(ConformanceError, match=match):
            check_plant(name)
    finally:
        del PLANTS[name]


def test_library_controllers_outside_the_experiments_conform():
    from jointlab.control import (
        TBVC,
        ActiveDamping,
        FeedForwardTorque,
        GravityCompensation,
        LowLevelTorqueControl,
        PITorqueLoop,
        TorqueSum,
    )
    from jointlab.models import GravityModel

    law = TorqueSum((FeedForwardTorque(), GravityCompensation(GravityModel(7.8)),
                     ActiveDamping(2.0)))
    check_controller(LowLevelTorqueControl(PITorqueLoop(), law, k_d=2.0))
    check_controller(TBVC(None, mode="naive"))
