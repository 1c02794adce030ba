"""``jointlab tune``: design an experiment's controller gains to a specification and verify
them (docs/tuning.md).

``tune(name, specs, sets, perturb, samples, seed) -> Outcome`` (``design``); specs from
``parse_spec("t90_s<=0.08")`` (``spec``); the gains file (``gains_file``) that ``jointlab
run --gains`` reads.
"""

from jointlab.tune.design import Outcome, tune
from jointlab.tune.spec import Spec, parse_spec

__all__ = ["Outcome", "Spec", "parse_spec", "tune"]
