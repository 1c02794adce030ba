"""Static and experiment fits: gravity from holds, K_od from a drop, the inertia.

Gravity (paper 000 Sec. III-A): in each hold (the limb still for ``min_hold_s``) the
actuator and external torques balance gravity, so the support torque f(theta) = tau + tau_ext
[N m] at the hold's mean angle is one sample of c_sin sin + c_cos cos + c0
(``jointlab.models.GravityModel``). If the log has ``tau_des``, the same holds give the
command-side model (what the P servo must be asked for) and the servo DC gain tau / tau_des.

K_od (Sec. III-B, Fig. 9): in a drop with the P servo at tau_des = 0, u = -K tau, so only
alpha = a^2 d3 and lambda = d2 + K a k are separable: tau' = -alpha theta_dot - lambda tau.
With the servo DC gain g = K a k / lambda (from holds), a k = lambda g / K and the K_od that
cancels the velocity term is alpha / (a k) = alpha K / (lambda g) [logged valve units per
rad/s]. Without g (g = 1, no leakage) this is low by the factor g. The paper's "simplified
model" regression u = K_od theta_dot is given for comparison (it also comes out ~g low).

Inertia: tau + tau_ext = I theta_ddot + b theta_dot + f(theta) by least squares (a swing or
a drop excites it well); optionally all signals low-passed by the same zero-phase filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from jointlab.errors import JointlabError, check_range
from jointlab.ident.logs import Record
from jointlab.ident.structured import iv_lstsq, lowpass
from jointlab.models import GravityModel


def _support(rec: Record) -> np.ndarray:
    te = rec.extra.get("tau_ext")
    if te is None:
        return rec.tau
    if not np.all(np.isfinite(te)):
        raise JointlabError("column 'tau_ext' has NaN/inf values")
    return rec.tau + te


def velocity_noise_rad_s(theta_dot: np.ndarray) -> float:
    """The white-noise std of a velocity signal [rad/s], from the median absolute
    sample-to-sample change (robust to the motion itself): 1.4826 MAD / sqrt(2)."""
    d = np.diff(np.asarray(theta_dot, dtype=float))
    if d.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(d)) / math.sqrt(2.0))


def find_holds(rec: Record, still_rad_s: float = 0.01, min_hold_s: float = 1.0,
               settle_fraction: float = 0.5) -> list[tuple[int, int]]:
    """Index ranges [i0, i1) where |theta_dot| < still_rad_s [rad/s] for at least
    min_hold_s [s]; the first settle_fraction of each is dropped (settling). A velocity
    whose sample-to-sample noise (``velocity_noise_rad_s``) is above still_rad_s / 10 is
    first averaged over the window that brings it to still_rad_s / 5 (a sensor's noise
    would otherwise break every hold)."""
    check_range("still_rad_s", still_rad_s, 0.0, 100.0, lo_open=True)
    check_range("min_hold_s", min_hold_s, 0.0, 1e5, lo_open=True)
    check_range("settle_fraction", settle_fraction, 0.0, 1.0, hi_open=True)
    om = rec.theta_dot
    sigma = velocity_noise_rad_s(om)
    if sigma > still_rad_s / 10.0:
        w = int(math.ceil((5.0 * sigma / still_rad_s) ** 2))
        om = np.convolve(om, np.full(w, 1.0 / w), mode="same")
    still = np.abs(om) < still_rad_s
    edges = np.diff(np.concatenate([[0], still.astype(int), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    n_min = int(round(min_hold_s / rec.dt))
    out = []
    for a, b in zip(starts, ends, strict=True):
        if b - a >= n_min:
            out.append((int(a) + int(settle_fraction * (b - a)), int(b)))
    return out


@dataclass(frozen=True)
class GravityFit:
    """Support-torque model from holds; hold angles [rad] and torques [N m]; command-side
    model and servo DC gain when tau_des was logged (else None)."""

    model: GravityModel
    hold_theta_rad: np.ndarray
    hold_torque_nm: np.ndarray
    rms_residual_nm: float
    command_model: GravityModel | None = None
    servo_dc_gain: float | None = None

    def to_json(self) -> dict:
        d: dict[str, float | None] = {"c_sin_nm": self.model.c_sin, "c_cos_nm": self.model.c_cos,
             "c0_nm": self.model.c0, "holds": int(self.hold_theta_rad.size),
             "rms_residual_nm": self.rms_residual_nm}
        if self.command_model is not None:
            d.update(command_c_sin_nm=self.command_model.c_sin,
                     command_c_cos_nm=self.command_model.c_cos,
                     command_c0_nm=self.command_model.c0, servo_dc_gain=self.servo_dc_gain)
        return d


def fit_gravity(rec: Record, terms: tuple[str, ...] = ("c_sin", "c_cos", "c0"),
                still_rad_s: float = 0.01, min_hold_s: float = 1.0) -> GravityFit:
    """Gravity model from the holds in a record (see the module doc)."""
    holds = find_holds(rec, still_rad_s, min_hold_s)
    if len(holds) < len(terms) + 1:
        raise JointlabError(f"gravity fit needs at least {len(terms) + 1} holds (limb still, "
                            f"|theta_dot| < {still_rad_s:g} rad/s for {min_hold_s:g} s); "
                            f"found {len(holds)}")
    sup = _support(rec)
    th = np.array([rec.theta[a:b].mean() for a, b in holds])
    tq = np.array([sup[a:b].mean() for a, b in holds])
    if np.ptp(th) < 0.1:
        raise JointlabError(f"gravity fit: holds span only {np.ptp(th):.3g} rad; need at "
                            "least 0.1 rad of different positions")
    model = GravityModel.fit(th, tq, terms)
    res = float(np.sqrt(np.mean((model(th) - tq) ** 2)))
    cmd, gain = None, None
    if "tau_des" in rec.extra:
        td = rec.extra["tau_des"]
        if np.all(np.isfinite(td)):
            tdh = np.array([td[a:b].mean() for a, b in holds])
            cmd = GravityModel.fit(th, tdh, terms)
            den = float(tdh @ tdh)
            gain = float(tq @ tdh / den) if den > 0 else None
    return GravityFit(model, th, tq, res, cmd, gain)


@dataclass(frozen=True)
class KodFit:
    """K_od from a drop [logged valve units per rad/s] and what gave it."""

    k_od: float
    k_od_stderr: float
    a2d3_nm_per_rad: float
    servo_pole_per_s: float  # lambda = d2 + K a k [1/s]
    k_torque: float
    servo_dc_gain: float
    k_od_simple: float  # regression u = K_od theta_dot, the paper's simplified model
    notes: list = field(default_factory=list)

    def to_json(self) -> dict:
        return {"k_od": self.k_od, "k_od_stderr": self.k_od_stderr,
                "a2d3_nm_per_rad": self.a2d3_nm_per_rad,
                "servo_pole_per_s": self.servo_pole_per_s, "k_torque": self.k_torque,
                "servo_dc_gain": self.servo_dc_gain, "k_od_simple": self.k_od_simple,
                "notes": list(self.notes)}


def servo_dc_gain(d2_per_s: float, ak_nm_per_s: float, valve_ratio: float,
                  k_torque: float) -> float:
    """tau / tau_des at rest of the P servo u = K (tau_des - tau) on a joint model
    (leakage d2 [1/s], a k [N m/s per model valve unit], valve_ratio model units per
    controller unit, K = k_torque [controller units per N m]): K a k r / (d2 + K a k r)."""
    for n, v in (("d2_per_s", d2_per_s), ("ak_nm_per_s", ak_nm_per_s),
                 ("valve_ratio", valve_ratio), ("k_torque", k_torque)):
        check_range(n, v, 0.0, 1e6, lo_open=n != "d2_per_s")
    g = k_torque * ak_nm_per_s * valve_ratio
    return float(g / (d2_per_s + g))


def fit_kod(rec: Record, k_torque: float, servo_dc_gain: float | None = None) -> KodFit:
    """K_od from a drop under the P servo at tau_des = 0 (see the module doc).

    k_torque: the servo gain [logged valve units per N m]; servo_dc_gain: tau / tau_des of
    the servo at rest (from ``fit_gravity`` on holds), None for 1 (no leakage).
    The noisy torque is instrumented by the angle (whose noise is independent of the
    torque sensor's); lagged torques are weak instruments when the servo keeps the torque
    small.
    """
    rec.require_uniform("K_od from a drop (--kind kod)")
    check_range("k_torque", k_torque, 0.0, 1e6, lo_open=True)
    notes = []
    if servo_dc_gain is None:
        servo_dc_gain = 1.0
        notes.append("servo DC gain not given: assumed 1 (no leakage), K_od comes out low "
                     "by that gain")
    check_range("servo_dc_gain", servo_dc_gain, 0.0, 1.0, lo_open=True)
    if np.max(np.abs(rec.theta_dot)) < 0.1:
        raise JointlabError("K_od fit needs a drop: the limb never moved faster than "
                            "0.1 rad/s")
    n = len(rec)
    tau, om = rec.tau, rec.theta_dot
    X = np.column_stack([om, tau, np.ones(n)])
    Z = np.column_stack([om, rec.theta, np.ones(n)])
    b, C, _ = iv_lstsq(X[:-1], np.diff(tau), Z[:-1], own=1)
    T = rec.dt
    alpha, lam = -b[0] / T, -b[1] / T
    if not (alpha > 0 and lam > 0):
        raise JointlabError("K_od fit: the drop gives a non-positive velocity or servo term; "
                            "is this a drop under the torque servo at tau_des = 0?")
    k_od = alpha * k_torque / (lam * servo_dc_gain)
    # delta method on (b0, b1): k = (b0 / b1) K / g
    g = np.array([1 / b[1], -b[0] / b[1] ** 2]) * k_torque / servo_dc_gain
    se = float(math.sqrt(max(g @ C[:2, :2] @ g, 0.0)))
    if not se < 0.1 * abs(k_od):
        notes.append(f"K_od poorly determined (standard error {se:.3g}): is this a drop?")
    u_log = rec.u / rec.valve_ratio
    moving = np.abs(om) > 0.05
    k_simple = float(u_log[moving] @ om[moving] / (om[moving] @ om[moving]))
    return KodFit(float(k_od), se, float(alpha), float(lam), float(k_torque),
                  float(servo_dc_gain), k_simple, notes)


@dataclass(frozen=True)
class InertiaFit:
    """Rigid-body fit: inertia [kg m^2], viscous friction [N m s/rad], gravity model."""

    inertia_kgm2: float
    inertia_stderr: float
    viscous_nms_per_rad: float
    gravity: GravityModel

    def to_json(self) -> dict:
        return {"inertia_kgm2": self.inertia_kgm2, "inertia_stderr": self.inertia_stderr,
                "viscous_nms_per_rad": self.viscous_nms_per_rad,
                "c_sin_nm": self.gravity.c_sin, "c_cos_nm": self.gravity.c_cos,
                "c0_nm": self.gravity.c0}


def fit_inertia(rec: Record, band_hz: float | None = None) -> InertiaFit:
    """I, b and f(theta) from tau_k + tau_ext_k = I (theta_dot_{k+1} - theta_dot_k) / dt
    + b theta_dot_k + f(theta_k) by least squares (the discrete model's velocity row).

    band_hz: low-pass every signal at band_hz [Hz] first (for a noisy theta_dot); the
    filter's edge transients (3 / band_hz seconds at each end) are dropped.
    The standard error assumes white residuals."""
    rec.require_uniform("the inertia fit")
    if np.ptp(rec.theta_dot) < 0.05:
        raise JointlabError("inertia fit needs motion: theta_dot varies by less than "
                            "0.05 rad/s")
    om, th, sup = rec.theta_dot, rec.theta, _support(rec)
    cols = [om, np.sin(th), np.cos(th)]
    k = 0
    if band_hz is not None:
        k = int(math.ceil(3.0 / (band_hz * rec.dt)))
        if 2 * k + 50 > len(rec):
            raise JointlabError(f"band_hz={band_hz:g} Hz: record too short to filter")
        om, sup = lowpass(om, band_hz, rec.dt), lowpass(sup, band_hz, rec.dt)
        cols = [om] + [lowpass(c, band_hz, rec.dt) for c in cols[1:]]
    acc = np.diff(om) / rec.dt
    X = np.column_stack([acc] + [c[:-1] for c in cols] + [np.ones(acc.size)])
    y = sup[:-1]
    sl = slice(k, acc.size - k)
    b, C, _ = iv_lstsq(X[sl], y[sl])
    return InertiaFit(float(b[0]), float(math.sqrt(max(C[0, 0], 0.0))), float(b[1]),
                      GravityModel(c_sin=float(b[2]), c_cos=float(b[3]), c0=float(b[4])))
