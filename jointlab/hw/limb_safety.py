"""The safety monitor of a limb: every check of ``SafetyMonitor`` per joint; one stops all.

``LimbLimits`` holds per-joint limits, by default (``limb_limits``) from the URDF and the
actuator map: position [lower - 0.05, upper + 0.05] rad (continuous joints: none), speed
``VEL_MARGIN`` x the URDF's velocity limit [rad/s] (else the family's default: 20 rad/s
electric, 10 rad/s hydraulic), measured torque ``EFFORT_MARGIN`` x the URDF's effort
[N m] (else none), and the command range of the actuator (electric: +-current_max_a [A];
hydraulic: +-5e4 valve units; ideal: +-torque_limit_nm [N m]), the rate limit one full
range per cycle. The loop's own limits (watchdog, round trip, sensor consistency) are a
``SafetyLimits``.

A violation on any joint trips the monitor: ``driver.stop()`` puts *every* joint in its safe
stop (the limb's one STOP; zero current, centred valve, zero torque), latched; the reason
names the joint (``joint NAME: ...``).
"""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from jointlab.errors import JointlabError
from jointlab.hw.safety import MAX_GAP_PERIODS, MAX_GAPS_IN_ROW, SafetyLimits, SafetyMonitor
from jointlab.signals import Command, JointState, Reference

#: position margin beyond the URDF's limits [rad]
POSITION_MARGIN_RAD = 0.05
#: speed and torque stops at these multiples of the URDF's velocity and effort limits [-]
VEL_MARGIN = 1.25
EFFORT_MARGIN = 1.25
#: the hydraulic valve's command range [controller valve units] (the single joint's)
HYDRAULIC_U_MAX = 5.0e4


@dataclass(frozen=True)
class LimbLimits:
    """Per-joint limits ((n,) tuples, joint order; SI / command units) and the loop's."""

    joints: tuple[str, ...]
    theta_min: tuple[float, ...]
    theta_max: tuple[float, ...]
    theta_dot_max: tuple[float, ...]
    tau_max: tuple[float, ...]
    u_max: tuple[float, ...]
    du_max: tuple[float, ...]
    loop: SafetyLimits = SafetyLimits()

    def __post_init__(self) -> None:
        n = len(self.joints)
        for f in ("theta_min", "theta_max", "theta_dot_max", "tau_max", "u_max", "du_max"):
            v = np.asarray(getattr(self, f), float)
            if v.shape != (n,) or np.any(np.isnan(v)):
                raise JointlabError(f"{f}: expected {n} values (one per joint), got {v.size}")
        lo, hi = np.asarray(self.theta_min), np.asarray(self.theta_max)
        for j in np.nonzero(~(lo < hi))[0]:
            raise JointlabError(f"joint {self.joints[j]}: theta_min={lo[j]!r} must be below "
                                f"theta_max={hi[j]!r}")
        for f in ("theta_dot_max", "tau_max", "u_max", "du_max"):
            v = np.asarray(getattr(self, f))
            for j in np.nonzero(~(v > 0))[0]:
                raise JointlabError(f"joint {self.joints[j]}: {f}={v[j]!r} must be > 0")


def _urdf_limits(text: str) -> dict[str, dict[str, float]]:
    """joint -> its <limit> attributes (floats) from a URDF's text."""
    out: dict[str, dict[str, float]] = {}
    for j in ET.fromstring(text).iter("joint"):
        lim = j.find("limit")
        if lim is not None:
            out[j.get("name", "")] = {k: float(v) for k, v in lim.attrib.items()}
    return out


def limb_limits(plant: Any, loop: SafetyLimits | None = None) -> LimbLimits:
    """The defaults for a ``LimbPlant`` (see the module docstring)."""
    from jointlab.limbs.actuators import ElectricActuator, HydraulicActuator, IdealActuator

    urdf = _urdf_limits(plant.description.text)
    lo, hi, vmax, tmax, umax = [], [], [], [], []
    for info, act in zip(plant.description.joints, plant.actuators, strict=True):
        lim = urdf.get(info.name, {})
        cont = info.lower_rad is None or info.upper_rad is None
        lo.append(-math.inf if cont else info.lower_rad - POSITION_MARGIN_RAD)
        hi.append(math.inf if cont else info.upper_rad + POSITION_MARGIN_RAD)
        v = lim.get("velocity", 0.0)
        vmax.append(VEL_MARGIN * v if v > 0 else
                    (10.0 if isinstance(act, HydraulicActuator) else 20.0))
        tmax.append(EFFORT_MARGIN * info.effort_nm if info.effort_nm else math.inf)
        if isinstance(act, ElectricActuator):
            umax.append(float(act.params.current_max_a))
        elif isinstance(act, IdealActuator):
            umax.append(float(act.torque_limit_nm))
        else:
            umax.append(HYDRAULIC_U_MAX)
    return LimbLimits(tuple(plant.joints), tuple(lo), tuple(hi), tuple(vmax), tuple(tmax),
                      tuple(umax), tuple(2.0 * u for u in umax),
                      SafetyLimits() if loop is None else loop)


class LimbSafetyMonitor(SafetyMonitor):
    """``SafetyMonitor`` over (n,) measurements and commands (see the module docstring)."""

    u_last: Any
    tau_des_last: Any
    _om_sum: Any
    _prev: Any

    def __init__(self, controller, driver, limits: LimbLimits, period_s: float = 1e-3,
                 history: int = 50) -> None:
        self.joint_limits = limits
        self.joints = limits.joints
        self.n = len(limits.joints)
        self._lim = {f: np.asarray(getattr(limits, f), float) for f in
                     ("theta_min", "theta_max", "theta_dot_max", "tau_max", "u_max",
                      "du_max")}
        L = self._lim
        self._lo = np.concatenate((L["theta_min"], -L["theta_dot_max"], -L["tau_max"]))
        self._hi = np.concatenate((L["theta_max"], L["theta_dot_max"], L["tau_max"]))
        self._u_lo, self._u_hi = -L["u_max"], L["u_max"]
        super().__init__(controller, driver, limits.loop, period_s, history)

    def rearm(self) -> None:
        """Clear a latched stop and the watchdog; the controller is reset."""
        super().rearm()
        self._ring: np.ndarray | None = None

    def _initial_command(self) -> None:
        held = self.driver.held_command()
        h = np.zeros(self.n) if held is None else np.asarray(held, float)
        self.u_last = np.where(np.isfinite(h), h, 0.0)
        self.tau_des_last = np.zeros(self.n)

    def trip(self, reason: str, k: int | None = None) -> None:
        super().trip(reason, k)
        self.u_last = np.full(self.n, math.nan)

    def _first(self, bad: np.ndarray) -> int | None:
        idx = np.nonzero(bad)[0]
        return int(idx[0]) if idx.size else None

    def _joint_stop(self, k: int, meas, j: int, what: str) -> Command:
        return self._stop(k, meas, f"joint {self.joints[j]}: {what}; every joint of the limb "
                                   f"was put in its safe stop")

    _DRIVEN = "the limb"
    _ALL_STOPPED = "every joint was stopped"

    def _nan(self) -> Command:
        nan = np.full(self.n, math.nan)
        return Command(nan, nan)  # type: ignore[arg-type]

    def cycle(self, k: int, meas: JointState | None, ref: Reference) -> Command:
        """Check, compute, limit and write one cycle's (n,) commands."""
        lim, L = self.limits, self._lim
        gated = self._gate(k, meas)
        if gated is not None:
            return gated
        assert meas is not None
        th, om, tau = (np.asarray(x, float) for x in (meas.theta, meas.theta_dot, meas.tau))
        t_meas = self.driver.meas_time_s
        t = k * self.period_s if t_meas is None else t_meas
        x = np.concatenate((th, om, tau))
        # the fast path: every check of every joint at once (NaN fails it); the slow one
        # below finds which joint and which limit
        ok = x.shape == self._lo.shape and bool(np.all((x >= self._lo) & (x <= self._hi))) \
            and not self.driver.meas_fault and math.isfinite(t)
        if not ok:
            if th.shape != (self.n,) or om.shape != (self.n,) or tau.shape != (self.n,):
                return self._stop(k, meas, f"measurement of {th.size} joints for {self.n}")
            j = self._first(~(np.isfinite(th) & np.isfinite(om) & np.isfinite(tau)))
            if j is not None:
                return self._joint_stop(k, meas, j, f"non-finite measurement (theta={th[j]!r}, "
                                                    f"theta_dot={om[j]!r}, tau={tau[j]!r})")
            if self.driver.meas_fault:
                return self._stop(k, meas, f"bad measurement: {self.driver.meas_fault}")
            if not math.isfinite(t):
                return self._stop(k, meas, f"non-finite sensor time {t!r} s in the measurement")
            j = self._first(~((L["theta_min"] <= th) & (th <= L["theta_max"])))
            if j is not None:
                return self._joint_stop(k, meas, j, f"theta={th[j]:.4g} rad outside the "
                                                    f"position limits [{L['theta_min'][j]:g}, "
                                                    f"{L['theta_max'][j]:g}] rad")
            j = self._first(~(np.abs(om) <= L["theta_dot_max"]))
            if j is not None:
                return self._joint_stop(k, meas, j, f"|theta_dot|={abs(om[j]):.4g} rad/s above "
                                                    f"the velocity limit "
                                                    f"{L['theta_dot_max'][j]:g} rad/s")
            j = self._first(~(np.abs(tau) <= L["tau_max"]))
            if j is not None:
                return self._joint_stop(k, meas, j, f"|tau|={abs(tau[j]):.4g} N m above the torque "
                                                    f"limit {L['tau_max'][j]:g} N m")
            return self._stop(k, meas, "measurement outside the limits")  # (not reached)
        timing = self._timing(k, meas, t)
        if timing is not None:
            return timing
        if lim.consistency_cycles:
            err = self._consistency_n(th, om, t)
            if not bool(np.all(err <= lim.consistency_tol_rad)):
                j = int(np.argmax(~(err <= lim.consistency_tol_rad)))
                return self._joint_stop(k, meas, j, f"sensor inconsistency: theta moved "
                                                    f"{err[j]:.3g} rad other than the integral "
                                                    f"of theta_dot "
                                                    f"(stuck or failed sensor)")
            if self._gaps >= MAX_GAPS_IN_ROW:
                return self._gap_stop(k, meas)
        t0 = time.perf_counter()
        try:
            cmd = self.controller.step(JointState(th, om, tau), ref)  # type: ignore[arg-type]
            u = np.array(cmd.u, float).reshape(self.n)
            tau_des = np.array(cmd.tau_des, float).reshape(self.n)
        except Exception as e:  # noqa: BLE001 - any controller fault stops the limb
            self.trip_exception("controller.step", e, k)
            self._record(k, meas, "exception")
            return self._nan()
        finally:
            self.compute_s = time.perf_counter() - t0
        j = self._first(~(np.isfinite(u) & np.isfinite(tau_des)))
        if j is not None:
            return self._joint_stop(k, meas, j, f"non-finite command (u={u[j]!r}, "
                                                f"tau_des={tau_des[j]!r})")
        sat = np.minimum(np.maximum(u, self._u_lo), self._u_hi)
        if not np.array_equal(sat, u):
            self.saturated += 1
        prev = self.u_last  # finite: NaN only while stopped, and a stop latches
        du = L["du_max"]
        lim_u = np.minimum(np.maximum(sat, prev - du), prev + du)
        if not np.array_equal(lim_u, sat):
            self.rate_limited += 1
        self.driver.write(lim_u)
        self.u_last, self.tau_des_last = lim_u, tau_des
        self._record(k, meas, "")
        return Command(lim_u, tau_des)  # type: ignore[arg-type]

    def _consistency_n(self, th: np.ndarray, om: np.ndarray, t: float) -> np.ndarray:
        """Per joint |theta change - integral of theta_dot| over the last n intervals [rad]
        (``SafetyMonitor._consistency`` on a ring of (n,) rows)."""
        n = self.limits.consistency_cycles
        prev = self._prev
        if prev is not None and t - prev[1] > MAX_GAP_PERIODS * self.period_s:
            self._gaps += 1
            prev = None
            self._ring = None
        elif prev is not None:
            self._gaps = 0
        if self._ring is None:
            self._ring = np.empty((n + 1, self.n))  # theta of the window
            self._incs = np.zeros((n, self.n))  # theta_dot's trapezoids
            self._om_sum = np.zeros(self.n)
            self._count = 0
        ring, incs, c = self._ring, self._incs, self._count
        if prev is not None:
            inc = 0.5 * (prev[0] + om) * (t - prev[1])
            i = (c - 1) % n
            self._om_sum += inc - incs[i]  # the oldest interval leaves the window
            incs[i] = inc
        ring[c % (n + 1)] = th
        self._count = c + 1
        self._prev = (om, t)
        oldest = ring[max(0, c - n) % (n + 1)]
        return np.abs((th - oldest) - self._om_sum)

    def _record(self, k: int, meas: JointState | None, event: str) -> None:
        # references only (the arrays are not changed after): converted in ``report``
        self.history.append((k, meas, self.u_last, self.tau_des_last, event))

    def report(self) -> dict:
        """``SafetyMonitor.report`` with the per-joint limits and the stopped joint."""
        def arr(x):
            return None if x is None else [None if not math.isfinite(v) else float(v)
                                           for v in np.asarray(x, float).ravel()]

        last = [{"cycle": k, "theta": arr(m.theta if m else None),
                 "theta_dot": arr(m.theta_dot if m else None),
                 "tau": arr(m.tau if m else None), "u": arr(u), "tau_des": arr(td),
                 "event": ev} for k, m, u, td, ev in self.history]
        reason = self.reason or ""
        joint = reason.split(":", 1)[0][len("joint "):] if reason.startswith("joint ") \
            else None
        lim = {k: [None if not math.isfinite(x) else x for x in v] if isinstance(v, tuple)
               and k != "joints" else v for k, v in asdict(self.joint_limits).items()}
        return {"stopped": self.stopped, "reason": self.reason, "stop_cycle": self.stop_cycle,
                "stopped_joint": joint, "joints": list(self.joints),
                "saturated_cycles": self.saturated, "rate_limited_cycles": self.rate_limited,
                "held_cycles": self.held, "max_round_trip_s": self.max_latency_s,
                "limits": lim, "last_cycles": last}
