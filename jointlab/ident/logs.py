"""Load and check a log for identification (jointlab.ident reads logs, never control code).

A usable record has the columns ``t`` [s], ``theta`` [rad], ``theta_dot`` [rad/s], ``tau``
[N m] and ``u`` (valve command), is uniformly sampled with t increasing, holds no NaN or inf
and has at least ``min_samples`` rows. Every failure is a one-line JointlabError.

Valve units. The printed model's B is in the *model's* valve units; a log's ``u`` may be in
the robot controller's units. ``valve_ratio`` (model units per logged unit) converts:
``u_model = valve_ratio * u``. It is taken from the caller, else from the log's meta key
``valve_ratio`` (our simulated logs write it), else 1 (u already in model units).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jointlab.errors import JointlabError, check_range, shown
from jointlab.log import Log

REQUIRED = ("t", "theta", "theta_dot", "tau", "u")
#: relative spread of the sampling interval tolerated as "uniform" [-]
UNIFORM_TOL = 1e-3
#: fewest samples in each part of a fit / held-out split [-]
MIN_PART = 50


@dataclass(frozen=True)
class Record:
    """A checked record: arrays of equal length, period dt [s], u in model valve units."""

    t: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    tau: np.ndarray
    u: np.ndarray  # model valve units (valve_ratio * logged u)
    dt: float
    valve_ratio: float
    extra: dict
    meta: dict

    def __len__(self) -> int:
        return self.t.size

    def split(self, fraction: float, min_part: int = MIN_PART, name: str = "fraction"
              ) -> tuple[Record, Record]:
        """The first ``fraction`` of the record (for fitting) and the rest (held out); each
        part must hold at least ``min_part`` samples (``name``: the option, for the error)."""
        check_range(name, fraction, 0.0, 1.0, lo_open=True, hi_open=True)
        n = len(self)
        k = int(round(fraction * n))
        if min(k, n - k) < min_part:
            lo, hi = min_part / n, 1.0 - min_part / n
            span = (f"allowed for this record [{lo:.3g}, {hi:.3g}]" if lo <= hi else
                    f"the record needs at least {2 * min_part} samples")
            raise JointlabError(f"{name}={fraction:g} splits {n} samples into {k} to fit and "
                                f"{n - k} to score; each part needs at least {min_part} "
                                f"({span})")
        return self.slice(0, k), self.slice(k, len(self))

    def slice(self, i0: int, i1: int) -> Record:
        """Rows i0 <= i < i1."""
        ex = {n: v[i0:i1] for n, v in self.extra.items()}
        return Record(self.t[i0:i1], self.theta[i0:i1], self.theta_dot[i0:i1],
                      self.tau[i0:i1], self.u[i0:i1], self.dt, self.valve_ratio, ex, self.meta)

    def column(self, name: str) -> np.ndarray:
        """A standard or extra column by name."""
        if name in ("t", "theta", "theta_dot", "tau", "u"):
            return getattr(self, name)
        try:
            return self.extra[name]
        except KeyError:
            raise JointlabError(f"log has no column {name!r}; columns: "
                                f"{', '.join(list(REQUIRED) + list(self.extra))}") from None


def load_log(source: str | Path | Log, min_samples: int = 200,
             valve_ratio: float | None = None) -> Record:
    """Read (if a path) and check a log; returns a ``Record``.

    min_samples: fewest rows accepted; valve_ratio: model valve units per logged unit of
    ``u`` (None: meta ``valve_ratio`` or 1).
    """
    lg = source if isinstance(source, Log) else Log.from_csv(source)
    name = getattr(source, "name", "log") if not isinstance(source, Log) else "log"
    missing = [c for c in REQUIRED if c not in lg]
    if missing:
        raise JointlabError(f"{name}: missing column(s) {', '.join(missing)}; required: "
                            f"{', '.join(REQUIRED)}")
    n = len(lg)
    if n < min_samples:
        raise JointlabError(f"{name}: {n} samples is too short a record; need at least "
                            f"{min_samples}")
    cols = {c: np.asarray(lg[c], dtype=float) for c in lg.names}
    for c in REQUIRED:
        bad = ~np.isfinite(cols[c])
        if bad.any():
            raise JointlabError(f"{name}: column {c!r} has {int(bad.sum())} NaN/inf value(s), "
                                f"first at row {int(np.argmax(bad))}")
    t = cols["t"]
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        raise JointlabError(f"{name}: time column 't' is not increasing at row {i + 1} "
                            f"(t={t[i]:.6g} then {t[i + 1]:.6g} s)")
    dt = float(np.median(d))
    spread = float(np.max(np.abs(d - dt)) / dt)
    if spread > UNIFORM_TOL:
        raise JointlabError(f"{name}: time column 't' is not uniformly sampled (interval "
                            f"varies by {100 * spread:.3g} % of {dt:g} s; allowed "
                            f"{100 * UNIFORM_TOL:g} %)")
    if valve_ratio is None:
        meta_ratio = lg.meta.get("valve_ratio", 1.0) if isinstance(lg.meta, dict) else 1.0
        valve_ratio = meta_number(name, "valve_ratio", meta_ratio, 0.0, 1e6, lo_open=True)
    check_range("valve_ratio", valve_ratio, 0.0, 1e6, lo_open=True)
    extra = {c: v for c, v in cols.items() if c not in REQUIRED}
    return Record(t, cols["theta"], cols["theta_dot"], cols["tau"], valve_ratio * cols["u"],
                  dt, float(valve_ratio), extra, dict(lg.meta) if isinstance(lg.meta, dict)
                  else {})


def meta_number(log_name: str, key: str, value: object, lo: float, hi: float, *,
                lo_open: bool = False) -> float:
    """A number from a log's meta, checked: a one-line JointlabError naming the log and the
    key for a value of the wrong type or out of [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise JointlabError(f"{log_name}: meta {key} is {type(value).__name__} "
                            f"{shown(value)}; expected a number")
    return check_range(f"{log_name}: meta {key}", value, lo, hi, lo_open=lo_open)


def finite_column(rec: Record, name: str) -> np.ndarray:
    """An extra column, checked for NaN/inf (one-line error naming it)."""
    v = rec.column(name)
    bad = ~np.isfinite(v)
    if bad.any():
        raise JointlabError(f"column {name!r} has {int(bad.sum())} NaN/inf value(s), first "
                            f"at row {int(np.argmax(bad))}")
    return v
