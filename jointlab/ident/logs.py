"""Load and check a log for identification (jointlab.ident reads logs, never control code).

A usable record has the columns ``t`` [s], ``theta`` [rad], ``theta_dot`` [rad/s], ``tau``
[N m] and ``u`` (valve command), is uniformly sampled with t increasing, holds no NaN or inf
and has at least ``min_samples`` rows. Every failure is a one-line JointlabError.

Robot logs (``jointlab run --robot``: MCAP, or its CSV export) have a row per executed
cycle with the columns ``fresh`` (1: a new measurement this cycle) and ``meas_time_s`` (the
joint's sensor time). They are read on their *fresh samples*: one sample per measurement
(its state; the command is the one the joint reports it applied up to the next
measurement, column ``u_applied`` of that measurement's row, where the log has it, else
the last one sent before the next measurement, i.e. the one the joint held), placed on the
joint's period grid by the sensor time. Cycles the loop skipped,
or measurements that never came, leave gaps: ``Record.steps`` says how many joint periods
lie between consecutive samples, the fits use only one-period transitions and the
free-run simulations carry the state across a gap with the held command. Nothing is
interpolated. Rows before the first measurement and after a stop are dropped; what was
dropped is in ``Record.dropped``.

Valve units. The printed model's B is in the *model's* valve units; a log's ``u`` may be in
the robot controller's units. ``valve_ratio`` (model units per logged unit) converts:
``u_model = valve_ratio * u``. It is taken from the caller, else from the log's meta key
``valve_ratio`` (our simulated and robot logs write it); a log without it is an error
(never a silent 1) where the fit uses u.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jointlab.errors import JointlabError, check_range, shown
from jointlab.log import Log, read_any
from jointlab.params import did_you_mean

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
    #: joint periods from sample i to i + 1 (n - 1 ints); None: uniformly sampled
    steps: np.ndarray | None = None
    #: what loading left out (robot logs: rows, stale cycles, gaps), for the report
    dropped: dict | None = None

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
        i0, i1, _ = slice(i0, i1).indices(len(self))
        st = None if self.steps is None else self.steps[i0:max(i1 - 1, i0)]
        return Record(self.t[i0:i1], self.theta[i0:i1], self.theta_dot[i0:i1],
                      self.tau[i0:i1], self.u[i0:i1], self.dt, self.valve_ratio, ex, self.meta,
                      st, self.dropped)

    @property
    def uniform(self) -> bool:
        """True if every sample follows the previous one by exactly one period."""
        return self.steps is None or bool(np.all(self.steps == 1))

    def require_uniform(self, what: str) -> None:
        """Raise (one line, naming ``what``) if the record has gaps."""
        if not self.uniform:
            assert self.steps is not None
            gaps = int(np.sum(self.steps > 1))
            raise JointlabError(f"{what} needs a gap-free record; this one has {gaps} gap(s) "
                                f"(missing or skipped cycles); use --kind model, or a log "
                                f"without skipped cycles")

    def transitions(self, lag: int = 0) -> np.ndarray:
        """Indices i whose transitions i -> i + 1 and the ``lag`` before it are all one
        period long (for a one-step fit with instruments ``lag`` samples back)."""
        n = len(self)
        if self.steps is None:
            return np.arange(lag, n - 1)
        ok = (self.steps == 1).astype(int)
        if ok.size < lag + 1:
            return np.arange(0)
        full = np.convolve(ok, np.ones(lag + 1, dtype=int), mode="valid") == lag + 1
        return np.flatnonzero(full) + lag

    def grid_u(self) -> tuple[np.ndarray, np.ndarray]:
        """The command on the joint's period grid (each sample's u held until the next
        sample) and each sample's index on that grid."""
        if self.steps is None:
            return self.u, np.arange(len(self))
        idx = np.concatenate([[0], np.cumsum(self.steps)]).astype(int)
        reps = np.append(self.steps, 1).astype(int)
        return np.repeat(self.u, reps), idx

    def column(self, name: str) -> np.ndarray:
        """A standard or extra column by name."""
        if name in ("t", "theta", "theta_dot", "tau", "u"):
            return getattr(self, name)
        try:
            return self.extra[name]
        except KeyError:
            cols = list(REQUIRED) + list(self.extra)
            raise JointlabError(f"log has no column {name!r}{did_you_mean(name, cols)}; "
                                f"columns: {', '.join(cols)}") from None


def load_log(source: str | Path | Log, min_samples: int = 200,
             valve_ratio: float | None = None, need_valve_ratio: bool = True,
             period_s: float | None = None) -> Record:
    """Read (if a path: CSV or MCAP) and check a log; returns a ``Record``.

    min_samples: fewest samples accepted; valve_ratio: model valve units per logged unit of
    ``u`` (None: the meta's ``valve_ratio``; missing there is an error if need_valve_ratio,
    else 1, for fits that do not use u). A log with ``fresh`` and ``meas_time_s`` columns
    (a robot log) is read on its fresh samples (see the module doc) on the grid of its
    control period: ``period_s`` [s], else the meta's ``control_period_s``; a robot log
    with neither is an error (never a period guessed from the samples).
    """
    lg, name = read_any(source)
    missing = [c for c in REQUIRED if c not in lg]
    if missing:
        others = [n for n in lg.names if n not in REQUIRED]
        raise JointlabError(f"{name}: missing column(s) "
                            f"{', '.join(c + did_you_mean(c, others) for c in missing)}; "
                            f"required: {', '.join(REQUIRED)}")
    meta = dict(lg.meta) if isinstance(lg.meta, dict) else {}
    cols = {c: np.asarray(lg[c], dtype=float) for c in lg.names}
    steps = dropped = None
    if "fresh" in cols:
        cols, steps, dropped, dt_robot = _fresh_samples(name, cols, meta, period_s)
    n = cols["t"].size
    if n < min_samples:
        kind = " fresh" if steps is not None else ""
        raise JointlabError(f"{name}: {n}{kind} samples is too short a record; need at "
                            f"least {min_samples}")
    for c in REQUIRED:
        bad = ~np.isfinite(cols[c])
        if bad.any():
            raise JointlabError(f"{name}: column {c!r} has {int(bad.sum())} NaN/inf value(s), "
                                f"first at row {int(np.argmax(bad))}")
    t = cols["t"]
    if steps is not None:
        dt = dt_robot
    else:
        d = np.diff(t)
        if np.any(d <= 0):
            i = int(np.argmax(d <= 0))
            raise JointlabError(f"{name}: time column 't' is not increasing at row {i + 1} "
                                f"(t={t[i]:.6g} then {t[i + 1]:.6g} s)")
        dt = float(np.median(d))
        spread = float(np.max(np.abs(d - dt)) / dt)
        if period_s is not None and abs(period_s - dt) > UNIFORM_TOL * dt:
            raise JointlabError(f"{name}: --period-s {period_s:g} s differs from the log's "
                                f"sampling interval {dt:g} s")
        if spread > UNIFORM_TOL:
            raise JointlabError(f"{name}: time column 't' is not uniformly sampled (interval "
                                f"varies by {100 * spread:.3g} % of {dt:g} s; allowed "
                                f"{100 * UNIFORM_TOL:g} %; a robot log needs its 'fresh' "
                                f"and 'meas_time_s' columns)")
    if valve_ratio is None:
        if "valve_ratio" in meta:
            valve_ratio = meta_number(name, "valve_ratio", meta["valve_ratio"], 0.0, 1e6,
                                      lo_open=True)
        elif need_valve_ratio:
            raise JointlabError(f"{name}: no valve ratio: the log's meta has no valve_ratio; "
                                f"pass --valve-ratio R (model valve units per logged unit "
                                f"of u; 1 if u is in model units)")
        else:
            valve_ratio = 1.0
    check_range("valve_ratio", valve_ratio, 0.0, 1e6, lo_open=True)
    extra = {c: v for c, v in cols.items() if c not in REQUIRED}
    return Record(t, cols["theta"], cols["theta_dot"], cols["tau"], valve_ratio * cols["u"],
                  dt, float(valve_ratio), extra, meta, steps, dropped)


#: columns of a robot log that describe the cycle, not the joint (dropped from a Record)
_CYCLE_COLS = ("fresh", "stopped", "meas_time_s", "lateness_s", "compute_s", "u_applied")


def _fresh_samples(name: str, cols: dict, meta: dict, period: float | None
                   ) -> tuple[dict, np.ndarray, dict, float]:
    """A robot log's rows reduced to one sample per measurement (see the module doc):
    (columns, steps between samples, what was dropped, period [s])."""
    rows = cols["t"].size
    fresh = cols["fresh"] == 1
    state = np.isfinite(cols["theta"]) & np.isfinite(cols["theta_dot"]) & \
        np.isfinite(cols["tau"])
    stopped = cols["stopped"] == 1 if "stopped" in cols else np.zeros(rows, bool)
    live = ~stopped & np.isfinite(cols["u"])
    seen = np.cumsum(fresh & state) > 0  # rows from the first measurement on
    no_meas = int(np.sum(~seen))
    keep = seen & live
    n_stopped = int(np.sum(seen & ~live))
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        raise JointlabError(f"{name}: no cycle with a measurement and a command")
    # one sample per measurement: its fresh row's state, the last command before the next
    first = fresh[idx] & state[idx]
    first[0] = True
    group = np.cumsum(first) - 1
    starts = idx[first]
    last = np.zeros(starts.size, dtype=int)
    last[group] = idx  # the last row of each group wins
    if period is None:
        if "control_period_s" not in meta:
            raise JointlabError(f"{name}: a robot log without its control period: the "
                                f"meta has no control_period_s; pass --period-s T (the "
                                f"joint's control period [s])")
        period = meta_number(name, "control_period_s", meta["control_period_s"], 0.0, 1.0,
                             lo_open=True)
    dt = check_range("period_s", period, 0.0, 1.0, lo_open=True)
    mt = cols.get("meas_time_s")
    if mt is not None and np.all(np.isfinite(mt[starts])):
        tt, clock = mt[starts], "meas_time_s"
    else:  # the driver gives no sensor time: the loop's time of each fresh row
        tt, clock = cols["t"][starts], "t"
    d = np.diff(tt)
    r = d / dt
    steps = np.rint(r).astype(int)
    bad = (steps < 1) | (np.abs(r - steps) > 0.01)
    if bad.any():
        i = int(np.argmax(bad))
        raise JointlabError(f"{name}: '{clock}' of the measurements is not on the "
                            f"{dt:g} s grid at sample {i + 1} ({tt[i]:.6g} then "
                            f"{tt[i + 1]:.6g} s)")
    out = {c: v[starts] for c, v in cols.items() if c not in _CYCLE_COLS}
    out["u"] = cols["u"][last]
    source = "u: the last command sent before the next measurement"
    ua = cols.get("u_applied")
    if ua is not None and starts.size > 1:
        # what the joint reports it applied up to the next measurement, where it says
        nxt = ua[starts[1:]]
        ok = np.isfinite(nxt)
        if ok.any():
            out["u"][:-1] = np.where(ok, nxt, out["u"][:-1])
            source = (f"u_applied: the command the joint reports it applied (for "
                      f"{int(ok.sum())} of {ok.size} transitions; u for the rest)")
    if "tau_des" in cols:
        out["tau_des"] = cols["tau_des"][last]
    out["t"] = tt - tt[0] + cols["t"][starts[0]]
    gaps = steps > 1
    dropped = {"rows": rows, "samples": int(starts.size),
               "rows_before_first_measurement": no_meas, "rows_stopped": n_stopped,
               "stale_rows": int(idx.size - starts.size),
               "gaps": int(gaps.sum()), "missing_samples": int(np.sum(steps - 1)),
               "longest_gap_s": float(steps.max() * dt) if steps.size else 0.0,
               "clock": clock, "command_source": source}
    return out, steps, dropped, dt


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
