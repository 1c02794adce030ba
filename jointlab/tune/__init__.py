"""``jointlab tune``: design an experiment's controller gains to a specification and verify
them (docs/tuning.md).

``tune(name, specs, sets, perturb, samples, seed) -> Outcome`` (``design``); specs from
``parse_spec("t90_s<=0.08")`` (``jointlab.design.spec``); the gains file (``gains_file``)
that ``jointlab run --gains`` reads.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from jointlab.design.spec import Spec, parse_spec

if TYPE_CHECKING:
    from jointlab.tune.design import Outcome, tune


def __getattr__(name: str) -> Any:
    """``Outcome`` and ``tune`` load the design module (the experiments, the margins) when
    first used, not when the CLI's parser imports ``jointlab.cli.tune``."""
    if name in ("Outcome", "tune"):
        from jointlab.tune import design

        return getattr(design, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["Outcome", "Spec", "parse_spec", "tune"]
