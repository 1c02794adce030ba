"""Identification of an electric joint (motor with current loop, compliant gear, torque
sensor, link under gravity; e.g. ``electric-armar6``) from logs of t, theta, theta_dot, tau
and the current set point u [A] (``jointlab identify --kind electric LOG [LOG ...]``).

Model (motor-side quantities reflected to the output, theta_m the gear input's angle):

    link:  J_l theta''   = tau_s - (c_sin sin theta + c_cos cos theta) - b_l theta' - c_l sgn theta'
    motor: J_m theta_m'' = K i - tau_s - b_m theta_m' - c_m sgn theta_m'
    gear:  tau_s = k (theta_m - theta) + d (theta_m' - theta')

with K = N k_t [N m/A] the torque per ampere at the output and i the motor current (u one
period earlier, less the current loop's lag). The sensor reads tau_s through a short lag.

Method (established ones, in three steps):

1. Link row, linear least squares: tau = J_l theta'' + b_l theta' + c_l sgn theta' + c_sin sin
   theta + c_cos cos theta - T_s tau' (T_s: the sensor's lag, first order).
2. Motor row, linear least squares: tau = K u_prev - K T_i u_prev' - J_m theta_m'' -
   b_m theta_m' - c_m sgn theta_m' - T_s tau', with theta_m'' = theta'' + tau''/k and
   theta_m' = theta' + tau'/k (k from step 3; infinite on the first pass).
3. Gear stiffness k, damping d and a delay T_d (current loop, sample and hold, sensor) from
   the frequency response u -> tau (Welch; the closed-loop form S_ry / S_ru with the
   reference tau_ff where it varies), fitted with ``scipy.optimize.least_squares`` to the
   two-mass model G = K e^(-s T_d) / (1 + Z_m / Z_l + Z_m / (k + d s)), Z_m = J_m s^2 + b_m s,
   Z_l = J_l s^2 + b_l s + k_g, the other parameters fixed from steps 1-2. Steps 2 and 3 are
   repeated once with the new k.

Every column of the regressions is taken through the same zero-phase Butterworth low-pass
(the equations stay exact for the filtered signals; derivatives by central differences of
the filtered signals), cut ``edge`` off each end, and decimated to about twice the corner so
that the residuals are nearly white; the standard errors are Newey-West (HAC) ones. The sign
regressor is sat(theta' / omega_dz); rests (|theta'| < still_rad_s for longer than
min_rest_s) are left out (static friction is not Coulomb friction). A robot log's gaps
split it into segments, each filtered on its own (nothing is interpolated).

A log that does not excite a parameter leaves it out (``ElectricFit.not_identified`` says
why): the gear stiffness needs a frequency response with coherent bins around the gear mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize
from scipy import signal as sps

from jointlab.errors import JointlabError, check_range
from jointlab.ident.frequency import FrequencyResponse, estimate_response
from jointlab.ident.logs import Record

GRAVITY = 9.81
#: shortest gap-free stretch of a record that is used [s]
MIN_SEGMENT_S = 2.0


@dataclass(frozen=True)
class Estimate:
    """One identified parameter: value and standard error in ``unit``; ``source`` the step
    that gave it (link row, motor row, frequency response)."""

    name: str
    value: float
    stderr: float
    unit: str
    source: str

    @property
    def relative_stderr(self) -> float:
        """stderr / |value| [-]."""
        return self.stderr / abs(self.value) if self.value != 0 else math.inf

    def to_json(self) -> dict:
        return {"name": self.name, "value": self.value, "stderr": self.stderr,
                "unit": self.unit, "source": self.source}


@dataclass(frozen=True)
class ElectricFit:
    """The estimates (``Estimate`` records), the parameters left out with the reason, the
    frequency response used for the gear (None if none), what each log gave (``logs``) and
    what the fit used (``summary``: seconds of rows, frequency bins, the gear fit's rms
    log-error)."""

    estimates: tuple[Estimate, ...]
    not_identified: dict[str, str]
    response: FrequencyResponse | None
    logs: list[dict] = field(default_factory=list)
    summary: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> Estimate:
        for e in self.estimates:
            if e.name == name:
                return e
        why = self.not_identified.get(name)
        raise JointlabError(f"{name} was not identified" + (f": {why}" if why else
                            f"; estimates: {', '.join(e.name for e in self.estimates)}"))

    def values(self) -> dict[str, float]:
        """{name: value} in the estimates' units."""
        return {e.name: e.value for e in self.estimates}

    def to_json(self) -> dict:
        return {"params": self.values(), "stderr": {e.name: e.stderr for e in self.estimates},
                "units": {e.name: e.unit for e in self.estimates},
                "source": {e.name: e.source for e in self.estimates},
                "not_identified": self.not_identified}


# -- preprocessing ---------------------------------------------------------------------------
@dataclass(frozen=True)
class _Rows:
    """Filtered, decimated regressor columns of all segments, stacked."""

    cols: dict[str, np.ndarray]
    used_s: float


@dataclass(frozen=True)
class Segment:
    """A stretch of a record on the joint's period grid dt [s]: the state (theta [rad],
    theta_dot [rad/s], tau [N m]) linearly interpolated over bridged gaps, the command u [A]
    and the reference tau_ff [N m] (None: not logged) held there, as the joint held them;
    ``measured`` marks the samples that were measured (only those enter the fits' rows)."""

    theta: np.ndarray
    theta_dot: np.ndarray
    tau: np.ndarray
    u: np.ndarray
    tau_ff: np.ndarray | None
    measured: np.ndarray
    dt: float

    def __len__(self) -> int:
        return self.theta.size


def grid_segments(rec: Record, max_gap_s: float, min_s: float
                  ) -> tuple[list[Segment], dict]:
    """The record cut at gaps longer than max_gap_s [s] into ``Segment``s of at least
    min_s [s] (shorter gaps bridged, see ``Segment``); and what was bridged and dropped."""
    dt, n = rec.dt, len(rec)
    steps = rec.steps if rec.steps is not None else np.ones(max(n - 1, 0), dtype=int)
    max_steps = max(1, int(math.floor(max_gap_s / dt + 1e-9)))
    cuts = np.flatnonzero(steps > max_steps) + 1
    edges = np.concatenate([[0], cuts, [n]]).astype(int)
    ref = rec.extra.get("tau_ff")
    segs, dropped_s, bridged, filled = [], 0.0, 0, 0
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        st = steps[a:b - 1]
        pos = np.concatenate([[0], np.cumsum(st)]).astype(int)
        m = int(pos[-1]) + 1
        if m * dt < min_s:
            dropped_s += (b - a) * dt
            continue
        g = np.arange(m)
        reps = np.append(st, 1).astype(int)
        measured = np.zeros(m, dtype=bool)
        measured[pos] = True
        r = None
        if ref is not None and np.all(np.isfinite(ref[a:b])):
            r = np.repeat(ref[a:b], reps)
        segs.append(Segment(np.interp(g, pos, rec.theta[a:b]),
                            np.interp(g, pos, rec.theta_dot[a:b]),
                            np.interp(g, pos, rec.tau[a:b]), np.repeat(rec.u[a:b], reps), r,
                            measured, dt))
        bridged += int(np.sum(st > 1))
        filled += int(m - (b - a))
    return segs, {"segments": len(segs), "bridged_gaps": bridged,
                  "interpolated_samples": filled, "dropped_s": dropped_s}


def _rests(om: np.ndarray, dt: float, still: float, min_rest_s: float, pad: int
           ) -> np.ndarray:
    """Samples at or near a rest: |om| < still for at least min_rest_s, widened by pad."""
    slow = np.abs(om) < still
    out = np.zeros_like(slow)
    n_min = max(1, int(round(min_rest_s / dt)))
    d = np.diff(np.concatenate([[0], slow.astype(int), [0]]))
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
        if b - a >= n_min:
            out[max(0, a - pad):b + pad] = True
    return out


def _rows(segs: list[Segment], f_c: float, omega_dz: float, still: float,
          min_rest_s: float, k_gear: float) -> _Rows:
    parts: dict[str, list[np.ndarray]] = {}
    used = 0.0
    km = 1.0 / k_gear if math.isfinite(k_gear) else 0.0
    for sg in segs:
        dt = sg.dt
        check_range("cutoff_hz", f_c, 0.0, 0.25 / dt, lo_open=True)
        sos = sps.butter(4, f_c, fs=1.0 / dt, output="sos")
        edge = int(math.ceil(1.5 / (f_c * dt)))
        dec = max(1, int(0.5 / (f_c * dt)))
        if len(sg) < 4 * edge + 20:
            continue
        th, om, tau = sg.theta, sg.theta_dot, sg.tau
        u_prev = np.concatenate([[sg.u[0]], sg.u[:-1]])  # the current at t_k

        def lp(x: np.ndarray, sos: np.ndarray = sos) -> np.ndarray:
            return sps.sosfiltfilt(sos, x)

        tau_f = lp(tau)
        dtau = np.gradient(tau_f, dt)
        om_f = lp(om)
        om_m = om + np.gradient(tau, dt) * km
        raw = {"tau": tau_f, "dtau": dtau, "om": om_f, "acc": np.gradient(om_f, dt),
               "sin": lp(np.sin(th)), "cos": lp(np.cos(th)),
               "sgn": lp(np.clip(om / omega_dz, -1.0, 1.0)),
               "sgn_m": lp(np.clip(om_m / omega_dz, -1.0, 1.0)), "u": lp(u_prev)}
        raw["du"] = np.gradient(raw["u"], dt)
        raw["om_m"] = raw["om"] + dtau * km
        raw["acc_m"] = raw["acc"] + np.gradient(dtau, dt) * km
        keep = sg.measured & ~_rests(om, dt, still, min_rest_s, edge)
        keep[:edge] = keep[-edge:] = False
        idx = np.flatnonzero(keep)[::dec]
        used += idx.size * dec * dt
        for k, v in raw.items():
            parts.setdefault(k, []).append(v[idx])
    if not parts:
        raise JointlabError(f"no stretch of at least {MIN_SEGMENT_S:g} s without a gap "
                            f"longer than max_gap_s in the log(s)")
    return _Rows({k: np.concatenate(v) for k, v in parts.items()}, used)


def ols_hac(X: np.ndarray, y: np.ndarray, lags: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Least squares y ~ X b (columns scaled to unit rms first) with the Newey-West
    covariance of b (Bartlett weights, ``lags`` lags). Returns (b, cov)."""
    n, k = X.shape
    if n <= 3 * k:
        raise JointlabError(f"least squares needs more than {3 * k} samples, got {n}")
    sc = np.sqrt(np.mean(X ** 2, axis=0))
    sc[sc == 0] = 1.0
    Xs = X / sc
    if np.linalg.cond(Xs) > 1e8:
        raise JointlabError("the log(s) do not excite the electric model: regressors are "
                            "collinear (run ident-elec-sweep and ident-elec-multisine)")
    bs, *_ = np.linalg.lstsq(Xs, y, rcond=None)
    r = y - Xs @ bs
    g = Xs * r[:, None]
    S = g.T @ g
    for lag in range(1, lags + 1):
        w = 1.0 - lag / (lags + 1)
        G = g[lag:].T @ g[:-lag]
        S += w * (G + G.T)
    Minv = np.linalg.inv(Xs.T @ Xs)
    cov = Minv @ S @ Minv * n / (n - k)
    return bs / sc, cov / np.outer(sc, sc)


# -- the three steps -------------------------------------------------------------------------
#: link row: y = tau, columns and (name, sign, unit) of each coefficient
_LINK = (("acc", "link_inertia_kgm2", 1.0, "kg m^2"),
         ("om", "link_viscous_nms_per_rad", 1.0, "N m s/rad"),
         ("sgn", "link_coulomb_nm", 1.0, "N m"),
         ("sin", "c_sin_nm", 1.0, "N m"),
         ("cos", "c_cos_nm", 1.0, "N m"),
         ("dtau", "sensor_lag_s", -1.0, "s"))
#: motor row: y = tau
_MOTOR = (("u", "torque_per_amp_nm_per_a", 1.0, "N m/A"),
          ("du", "_k_ti", -1.0, ""),
          ("acc_m", "motor_inertia_kgm2", -1.0, "kg m^2"),
          ("om_m", "motor_viscous_nms_per_rad", -1.0, "N m s/rad"),
          ("sgn_m", "motor_coulomb_nm", -1.0, "N m"),
          ("dtau", "_t_s_motor", -1.0, "s"))


def _row(rows: _Rows, spec, source: str, lags: int) -> tuple[dict[str, Estimate], np.ndarray]:
    X = np.column_stack([rows.cols[c] for c, *_ in spec])
    b, cov = ols_hac(X, rows.cols["tau"], lags)
    sign = np.array([s for *_, s, _ in spec])
    b, cov = b * sign, cov * np.outer(sign, sign)
    se = np.sqrt(np.diag(cov))
    return ({n: Estimate(n, float(b[i]), float(se[i]), unit, source)
             for i, (_, n, _, unit) in enumerate(spec)}, cov)


def two_mass_response(f_hz: np.ndarray, k_nm_a: float, j_m: float, b_m: float, j_l: float,
                      b_l: float, k_g: np.ndarray | float, k_gear: float, d_gear: float,
                      delay_s: float = 0.0) -> np.ndarray:
    """Response current -> transmitted torque [N m/A] of the two-mass model (module doc) at
    f_hz [Hz]: torque per amp k_nm_a, inertias j_m, j_l [kg m^2], viscous b_m, b_l [N m
    s/rad], gravity stiffness k_g [N m/rad], gear k_gear [N m/rad], d_gear [N m s/rad],
    pure delay delay_s [s]. The free mode is sqrt(k_gear (1/j_m + 1/j_l))."""
    s = 2j * np.pi * np.asarray(f_hz, dtype=float)
    zm = j_m * s * s + b_m * s
    zl = j_l * s * s + b_l * s + k_g
    return k_nm_a * np.exp(-s * delay_s) / (1.0 + zm / zl + zm / (k_gear + d_gear * s))


@dataclass(frozen=True)
class _Bins:
    f: np.ndarray
    h: np.ndarray
    k_g: np.ndarray
    response: FrequencyResponse | None


def _bins(segs: list[Segment], c_sin: float, c_cos: float, band: tuple[float, float],
          segment_s: float) -> _Bins:
    """Coherent bins of the response u -> tau in ``band`` [Hz] of every segment (Welch,
    Hann; the closed-loop form with the reference tau_ff where it varies), each with the
    gravity stiffness c_sin cos - c_cos sin at the segment's mean angle [N m/rad]."""
    fs, hs, kg = [], [], []
    best: FrequencyResponse | None = None
    for sg in segs:
        if len(sg) < 2 * int(round(segment_s / sg.dt)):
            continue
        r = sg.tau_ff if sg.tau_ff is not None and np.std(sg.tau_ff) > 0 else None
        try:
            fr = estimate_response(sg.u, sg.tau, sg.dt, r, segment_s, f_min_hz=band[0],
                                   f_max_hz=band[1], input_name="u", output_name="tau")
        except JointlabError:  # no input power in the band: nothing to learn here
            continue
        ok = fr.reliable
        if not ok.any():
            continue
        th = float(np.mean(sg.theta))
        fs.append(fr.frequency_hz[ok])
        hs.append(fr.response[ok])
        kg.append(np.full(int(ok.sum()), c_sin * math.cos(th) - c_cos * math.sin(th)))
        if best is None or ok.sum() > best.reliable.sum():
            best = fr
    if not fs:
        return _Bins(np.zeros(0), np.zeros(0, complex), np.zeros(0), None)
    return _Bins(np.concatenate(fs), np.concatenate(hs), np.concatenate(kg), best)


def _fit_gear(bins: _Bins, p: dict[str, float]) -> tuple[dict[str, Estimate], float]:
    """k, d and the delay from the bins (the other parameters fixed at p); returns the
    estimates and the rms log-error of the fit."""
    jm, jl = p["motor_inertia_kgm2"], p["link_inertia_kgm2"]

    def resid(x: np.ndarray) -> np.ndarray:
        g = two_mass_response(bins.f, p["torque_per_amp_nm_per_a"], jm,
                              p["motor_viscous_nms_per_rad"], jl,
                              p["link_viscous_nms_per_rad"], bins.k_g, math.exp(x[0]),
                              math.exp(x[1]), x[2])
        e = np.log(g / bins.h)
        return np.concatenate([e.real, e.imag])

    f_peak = float(bins.f[np.argmax(np.abs(bins.h))])
    k0 = (2 * math.pi * f_peak) ** 2 / (1.0 / jm + 1.0 / jl)
    d0 = 0.2 * math.sqrt(k0 / (1.0 / jm + 1.0 / jl))
    sol = optimize.least_squares(resid, [math.log(k0), math.log(d0), 1e-3],
                                 bounds=([math.log(10.0), math.log(1e-4), -0.01],
                                         [math.log(1e8), math.log(1e5), 0.01]))
    m = sol.fun.size
    s2 = float(sol.fun @ sol.fun) / max(m - 3, 1)
    cov = s2 * np.linalg.pinv(sol.jac.T @ sol.jac)
    k, d = math.exp(sol.x[0]), math.exp(sol.x[1])
    src = "frequency response"
    return ({"gear_stiffness_nm_per_rad": Estimate("gear_stiffness_nm_per_rad", k,
                                                   k * math.sqrt(cov[0, 0]), "N m/rad", src),
             "gear_damping_nms_per_rad": Estimate("gear_damping_nms_per_rad", d,
                                                  d * math.sqrt(cov[1, 1]), "N m s/rad", src),
             "response_delay_s": Estimate("response_delay_s", float(sol.x[2]),
                                          math.sqrt(cov[2, 2]), "s", src)},
            math.sqrt(2 * s2))


def fit_electric(recs: list[Record] | Record, cutoff_hz: float = 20.0,
                 omega_dz_rad_s: float = 0.01, still_rad_s: float = 0.02,
                 min_rest_s: float = 0.05, band_hz: tuple[float, float] = (10.0, 150.0),
                 segment_s: float = 2.0, max_gap_s: float = 0.02, lags: int = 5
                 ) -> ElectricFit:
    """Fit the electric joint's model (module doc) to one or more records (u the current
    set point [A]).

    cutoff_hz: corner of the zero-phase low-pass of the regressions [Hz]; omega_dz_rad_s:
    width of the sign regressor's linear zone [rad/s]; still_rad_s, min_rest_s: a rest
    (left out) [rad/s, s]; band_hz: frequencies of the gear fit [Hz]; segment_s: Welch
    segment [s]; max_gap_s: longest gap (missing or skipped cycles) bridged [s]; lags:
    Newey-West lags [-].
    """
    recs = [recs] if isinstance(recs, Record) else list(recs)
    if not recs:
        raise JointlabError("fit_electric needs at least one log")
    check_range("omega_dz_rad_s", omega_dz_rad_s, 0.0, 10.0, lo_open=True)
    check_range("still_rad_s", still_rad_s, 0.0, 10.0)
    check_range("segment_s", segment_s, 0.0, 1e4, lo_open=True)
    check_range("max_gap_s", max_gap_s, 0.0, 1.0)
    check_range("lags", lags, 0, 1000)
    check_range("band_hz[0]", band_hz[0], 0.0, band_hz[1], hi_open=True)
    segs, data = [], []
    for r in recs:
        sg, info = grid_segments(r, max_gap_s, MIN_SEGMENT_S)
        segs += sg
        data.append({"samples": len(r), "dt_s": r.dt, "uniform": r.uniform,
                     **(r.dropped or {}), **info})
    rows = _rows(segs, cutoff_hz, omega_dz_rad_s, still_rad_s, min_rest_s, math.inf)
    link, lcov = _row(rows, _LINK, "link row", lags)
    not_identified: dict[str, str] = {}
    bins = _bins(segs, link["c_sin_nm"].value, link["c_cos_nm"].value, band_hz, segment_s)
    k_gear, gear, rms = math.inf, dict[str, Estimate](), math.nan
    for i in range(3):  # motor row with the gear's k, then the gear with that row
        if i:
            rows = _rows(segs, cutoff_hz, omega_dz_rad_s, still_rad_s, min_rest_s, k_gear)
        motor, _cov = _row(rows, _MOTOR, "motor row", lags)
        if motor["torque_per_amp_nm_per_a"].value <= 0:
            raise JointlabError("N k_t came out <= 0: is u the motor current set point [A] "
                                "(and tau the joint torque, positive in +theta)?")
        p = {n: e.value for n, e in {**link, **motor}.items()}
        if bins.f.size < 6:
            not_identified.update(dict.fromkeys(
                ("gear_stiffness_nm_per_rad", "gear_damping_nms_per_rad", "response_delay_s"),
                f"fewer than 6 coherent frequency-response bins in {band_hz[0]:g}-"
                f"{band_hz[1]:g} Hz (run ident-elec-multisine)"))
            break
        gear, rms = _fit_gear(bins, p)
        k_gear = gear["gear_stiffness_nm_per_rad"].value
    est = {**link, **motor, **gear}
    # derived: m g l, m l and the gravity offset from (c_sin, c_cos), delta method
    cs, cc = est["c_sin_nm"].value, est["c_cos_nm"].value
    C = lcov[3:5, 3:5]
    mgl = max(math.hypot(cs, cc), 1e-12)  # (a horizontal joint: no gravity)
    g1 = np.array([cs, cc]) / mgl
    g2 = np.array([-cc, cs]) / mgl ** 2
    se_mgl = math.sqrt(float(g1 @ C @ g1))
    est["mgl_nm"] = Estimate("mgl_nm", mgl, se_mgl, "N m", "link row")
    est["mass_com_kgm"] = Estimate("mass_com_kgm", mgl / GRAVITY, se_mgl / GRAVITY, "kg m",
                                   "link row")
    est["gravity_offset_rad"] = Estimate("gravity_offset_rad", math.atan2(cc, cs),
                                         math.sqrt(float(g2 @ C @ g2)), "rad", "link row")
    K = est["torque_per_amp_nm_per_a"]
    kti = est.pop("_k_ti")
    est["current_delay_s"] = Estimate("current_delay_s", kti.value / K.value,
                                      kti.stderr / abs(K.value), "s", "motor row")
    est.pop("_t_s_motor")
    order = ("torque_per_amp_nm_per_a", "link_inertia_kgm2", "motor_inertia_kgm2",
             "link_viscous_nms_per_rad", "link_coulomb_nm", "motor_viscous_nms_per_rad",
             "motor_coulomb_nm", "mgl_nm", "mass_com_kgm", "gravity_offset_rad",
             "gear_stiffness_nm_per_rad", "gear_damping_nms_per_rad", "c_sin_nm", "c_cos_nm",
             "sensor_lag_s", "current_delay_s", "response_delay_s")
    summary = {"regression_s": rows.used_s, "frequency_bins": int(bins.f.size)}
    if gear:
        summary["gear_fit_rms_log_error"] = rms
    return ElectricFit(tuple(est[n] for n in order if n in est), not_identified,
                       bins.response, data, summary)


def identify_electric(paths: list, valve_ratio: float | None = None,
                      period_s: float | None = None) -> dict:
    """``jointlab identify --kind electric LOG [LOG ...]``: load each log (CSV or robot
    MCAP; u the motor current set point [A]) and fit them together; the JSON-ready result
    with each log's data under ``data``. valve_ratio (hydraulic only) must be None;
    period_s: robot logs' control period [s] (``load_log``)."""
    from jointlab.ident.logs import load_log

    if valve_ratio is not None:
        raise JointlabError("--valve-ratio applies to the hydraulic kinds (model, kod); "
                            "--kind electric takes u as the motor current set point [A]")
    recs = []
    for path in paths:
        rec = load_log(path, need_valve_ratio=False, period_s=period_s)
        _check_current(rec, getattr(path, "name", str(path)))
        recs.append(rec)
    fit = fit_electric(recs)
    out = fit.to_json()
    out["data"] = {"logs": [{"log": getattr(p, "name", str(p)), **d}
                            for p, d in zip(paths, fit.logs, strict=True)], **fit.summary}
    return out


def _check_current(rec: Record, name: str) -> None:
    """A log whose meta says its u is not a current (e.g. a hydraulic joint's valve
    command) is refused (one line)."""
    what = rec.meta.get("u_units") or rec.meta.get("command")
    if isinstance(what, str) and "[A]" not in what and "current" not in what:
        raise JointlabError(f"{name}: u is {what!r} (log meta); --kind electric needs the "
                            f"motor current set point [A]")
