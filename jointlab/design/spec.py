"""A tuning specification: ``METRIC<=BOUND`` / ``METRIC>=BOUND`` items, each with its slack.

The metric names are the experiment's own (``t90_s``, ``overshoot``,
``velocity_rms_error_rel``, ...), those of its companion runs (``stiffness_nm_per_rad``) and
the loop margins (``torque_loop_gain_margin_db``, ...). Margins are on by default (gain
margin >= 6 dB, phase margin >= 45 deg and, where the loop model gives one, a delay margin
>= ``DEFAULT_DELAY_MARGIN_PERIODS`` control periods on every loop the stack has); a user's
spec on the same metric replaces the default.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from jointlab.errors import JointlabError, shown
from jointlab.params import did_you_mean

_ITEM = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_.]*)\s*(<=|>=|<|>|=<|=>)\s*(\S+)\s*$")
#: gain margin [dB] and phase margin [deg] every loop must keep unless the spec says otherwise
DEFAULT_GAIN_MARGIN_DB = 6.0
DEFAULT_PHASE_MARGIN_DEG = 45.0
#: delay margin every loop must keep [control periods] beyond the delay it runs with
DEFAULT_DELAY_MARGIN_PERIODS = 2.0
#: the closed-loop stability flag (1 stable, 0 not), required by default
STABLE = "closed_loop_stable"
#: the loops whose margins the default spec covers (a loop the stack lacks is skipped)
LOOPS = ("torque_loop", "position_loop", "input_loop")


@dataclass(frozen=True)
class Spec:
    """One requirement: ``metric`` (SI units in its name) ``op`` ("<=" or ">=") ``bound``."""

    metric: str
    op: str
    bound: float
    default: bool = False  # one of the default margin requirements

    def __str__(self) -> str:
        return f"{self.metric}{self.op}{self.bound:g}"

    def slack(self, value: float | None) -> float:
        """How far ``value`` lies inside the bound, as a fraction of the bound's size
        (``max(|bound|, floor)``): >= 0 met, < 0 violated, -inf for a missing or NaN value.
        A margin of +inf (the loop never crosses) meets a ``>=`` bound with slack 1."""
        if value is None or math.isnan(value):
            return -math.inf
        if self.metric == STABLE:  # a flag: met or not, no size
            return 1.0 if (value >= self.bound) == (self.op == ">=") else -1.0
        if math.isinf(value):
            good = (value > 0) == (self.op == ">=")
            return 1.0 if good else -math.inf
        scale = max(abs(self.bound), _floor(self.metric))
        d = (self.bound - value) if self.op == "<=" else (value - self.bound)
        return d / scale

    def holds(self, value: float | None) -> bool:
        """Whether ``value`` meets the requirement."""
        return self.slack(value) >= 0.0

    def as_json(self) -> dict:
        return {"metric": self.metric, "op": self.op, "bound": self.bound,
                "default": self.default}


def _floor(metric: str) -> float:
    """The smallest scale of a slack (a bound of 0, e.g. overshoot<=0, still has a size)."""
    if metric.endswith("_db") or metric.endswith("_deg"):
        return 1.0
    if metric.endswith("_s"):
        return 1e-3
    return 1e-2


def parse_spec(item: str) -> Spec:
    """``METRIC<=BOUND`` or ``METRIC>=BOUND`` -> Spec; anything else is a one-line error."""
    m = _ITEM.match(str(item))
    if not m:
        raise JointlabError(f"--spec expects METRIC<=BOUND or METRIC>=BOUND (e.g. "
                            f"t90_s<=0.08), got {shown(item)}")
    name, op, text = m.groups()
    try:
        bound = float(text)
    except ValueError:
        raise JointlabError(f"--spec {name}: bound {shown(text)} is not a number") from None
    if not math.isfinite(bound):
        raise JointlabError(f"--spec {name}: bound {shown(text)} must be finite")
    op = "<=" if op in ("<", "<=", "=<") else ">="
    return Spec(name, op, bound)


def with_default_margins(specs: Sequence[Spec], loops: Iterable[str],
                         delay_margin_s: float | None = None) -> list[Spec]:
    """The user's specs plus the default margin bounds on ``loops`` (and, given
    ``delay_margin_s`` [s], a delay margin bound on each) and closed-loop stability, each
    unless the user gave a spec on that metric."""
    out = list(specs)
    given = {s.metric for s in specs}
    for loop in loops:
        bounds = [(f"{loop}_gain_margin_db", DEFAULT_GAIN_MARGIN_DB),
                  (f"{loop}_phase_margin_deg", DEFAULT_PHASE_MARGIN_DEG)]
        if delay_margin_s is not None:
            bounds.append((f"{loop}_delay_margin_s", float(delay_margin_s)))
        for metric, bound in bounds:
            if metric not in given:
                out.append(Spec(metric, ">=", bound, default=True))
    if STABLE not in given:
        out.append(Spec(STABLE, ">=", 1.0, default=True))
    return out


def check_names(specs: Sequence[Spec], available: Iterable[str], experiment: str) -> None:
    """A spec on a metric the experiment does not give is a one-line error (did you mean)."""
    names = sorted(set(available))
    seen: set[tuple[str, str]] = set()
    for s in specs:
        if (s.metric, s.op) in seen:
            raise JointlabError(f"--spec {s.metric}{s.op} given twice; give each bound once "
                                "(a <= and a >= on one metric make a band)")
        seen.add((s.metric, s.op))
        if s.metric not in names:
            main = [n for n in names if not n.endswith(("_up", "_down"))]
            raise JointlabError(f"--spec {s.metric}: {experiment} has no such metric"
                                f"{did_you_mean(s.metric, names)}; its metrics: "
                                f"{', '.join(main)}")


def min_slack(specs: Sequence[Spec], metrics: dict[str, float]) -> float:
    """The smallest slack over the specs (>= 0: all met)."""
    return min((s.slack(metrics.get(s.metric)) for s in specs), default=math.inf)


__all__ = ["DEFAULT_DELAY_MARGIN_PERIODS", "DEFAULT_GAIN_MARGIN_DB", "DEFAULT_PHASE_MARGIN_DEG",
           "LOOPS", "Spec", "check_names",
           "min_slack", "parse_spec", "with_default_margins"]
