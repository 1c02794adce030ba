"""The simulation loop, apart from plants and controllers.

``simulate`` owns the rates: it runs the controller every ``control_period`` [s], holds its
command over the plant's periods (the control period must be a whole multiple of
``plant.dt``), applies the disturbance torque each plant period, and records a ``Log``.
"""

from __future__ import annotations

import math

import numpy as np

from jointlab.control.base import Controller
from jointlab.disturbances import NoDisturbance
from jointlab.errors import JointlabError
from jointlab.log import Log, column_units, command_limits
from jointlab.plants.base import Plant
from jointlab.sensing import sensors_for
from jointlab.signals import Reference, Start, StartState


class Diverged(JointlabError):
    """The closed loop blew up (non-finite or runaway state)."""

    @classmethod
    def at(cls, t: float, theta: float, tau: float) -> Diverged:
        """The error for a run that left the bounds at t [s] with theta [rad], tau [N m]."""
        return cls(f"simulation diverged at t={t:.3f} s (theta={theta:.3g} rad, "
                   f"tau={tau:.3g} N m): the closed loop is unstable or the command is not "
                   f"finite with these parameters")


#: most plant steps one run may simulate (all its cases together; 2000 s at a 1 kHz plant):
#: about a minute of the Python loop and ~1 GB of log and reference arrays
MAX_STEPS = 2_000_000

#: |theta| beyond this [rad] or |tau| beyond this [N m] counts as diverged.
THETA_LIMIT = 1e3
TAU_LIMIT = 1e7


def control_substeps(control_period: float, plant_dt: float) -> int:
    """Plant steps per control period; raises unless it is a whole number >= 1."""
    n = control_period / plant_dt
    k = int(round(n))
    if k < 1 or abs(n - k) > 1e-9 * max(1.0, n):
        raise JointlabError(f"control_period={control_period:g} s must be a whole multiple "
                            f"of the plant period {plant_dt:g} s")
    return k


def time_grid(plant: Plant, duration: float, control_period: float | None
              ) -> tuple[float, int, int]:
    """Check the rates of a run: (control period [s], plant steps per period, periods).

    Raises a JointlabError for a non-positive duration, a period that is no whole multiple
    of ``plant.dt``, a duration shorter than one period or longer than ``MAX_STEPS``.
    """
    if not (math.isfinite(duration) and duration > 0):
        raise JointlabError(f"duration={duration!r} must be a positive number of seconds")
    period = plant.dt if control_period is None else float(control_period)
    n_sub = control_substeps(period, plant.dt)
    if duration / plant.dt > MAX_STEPS:
        raise JointlabError(f"duration={duration:g} s is {duration / plant.dt:.3g} plant steps; "
                            f"a simulation is limited to {MAX_STEPS} steps")
    n = int(round(duration / period))
    if n < 1:
        raise JointlabError(f"duration={duration:g} s is shorter than one control period")
    return period, n_sub, n


def plant_steps(plant: Plant, duration: float) -> float:
    """Plant steps [-] a run of ``duration`` [s] takes (inf for a duration that is not a
    finite number); no other check."""
    try:
        n = float(duration) / plant.dt
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        return math.inf
    return n if math.isfinite(n) else math.inf


def simulate(plant: Plant, controller: Controller, reference, duration: float,
             disturbance=None, x0: Start | None = None,
             control_period: float | None = None, seed: int | None = None,
             meta: dict | None = None) -> Log:
    """Run ``controller`` on ``plant`` for ``duration`` [s]; return the Log.

    reference: object with ``sample(t_array) -> Reference`` (see ``jointlab.trajectories``).
    disturbance: object with ``torque(t, state)`` [N m] and ``reset()``; default none.
    x0: initial true state (tau None -> the torque that holds the limb); default at rest at 0.
    Row k of the log holds the measurement the controller got at t_k (through the plant's
    sensors, ``plant.sensing``: quantised, noisy and one period late unless ideal), the
    command computed from it and the disturbance applied from t_k on. ``seed`` seeds the
    plant's noise and the sensors'. Raises ``Diverged`` if the state runs away.
    """
    period, n_sub, n = time_grid(plant, duration, control_period)
    dist = disturbance if disturbance is not None else NoDisturbance()
    t = np.arange(n) * period
    ref = reference.sample(t)
    r_th = np.broadcast_to(np.asarray(ref.theta, dtype=float), t.shape)
    r_om = np.broadcast_to(np.asarray(ref.theta_dot, dtype=float), t.shape)
    r_acc = np.broadcast_to(np.asarray(ref.theta_ddot, dtype=float), t.shape)
    r_ff = np.broadcast_to(np.asarray(ref.tau_ff, dtype=float), t.shape)
    if not all(np.all(np.isfinite(a)) for a in (r_th, r_om, r_acc, r_ff)):
        raise JointlabError("reference contains NaN or inf")

    x0 = x0 or StartState(0.0, 0.0)
    meas = plant.reset(x0.theta, x0.theta_dot, x0.tau, seed=seed)
    sensors = sensors_for(plant, n, seed)
    if sensors is not None:
        sensors.start(meas)
    controller.reset()
    dist.reset()
    extra_names = list(plant.signals())
    cols = {k: np.empty(n) for k in ("theta", "theta_dot", "tau", "tau_des", "u", "tau_ext")}
    extra = {k: np.empty(n) for k in extra_names}
    theta_c, om_c, tau_c = cols["theta"], cols["theta_dot"], cols["tau"]
    td_c, u_c, te_c = cols["tau_des"], cols["u"], cols["tau_ext"]
    dt = plant.dt
    ref_list = [Reference(a, b, c, d) for a, b, c, d in
                zip(r_th.tolist(), r_om.tolist(), r_acc.tolist(), r_ff.tolist(), strict=True)]
    for k in range(n):
        seen = meas if sensors is None else sensors.read(meas)
        cmd = controller.step(seen, ref_list[k])
        theta_c[k], om_c[k], tau_c[k] = seen.theta, seen.theta_dot, seen.tau
        td_c[k], u_c[k] = cmd.tau_des, cmd.u
        if extra_names:
            for name, v in plant.signals().items():
                extra[name][k] = v
        te_sum = 0.0
        tk = t[k]
        for j in range(n_sub):
            te = dist.torque(tk + j * dt, plant.true_state())
            te_sum += te
            meas = plant.step(cmd.u, te)
        te_c[k] = te_sum / n_sub
        if not (abs(meas.theta) < THETA_LIMIT and abs(meas.tau) < TAU_LIMIT
                and math.isfinite(cmd.u)):
            raise Diverged.at(tk, meas.theta, meas.tau)
    columns = {"t": t, **cols, "theta_ref": np.array(r_th), "theta_dot_ref": np.array(r_om),
               "tau_ff": np.array(r_ff), **extra}
    m = {"plant": plant.name, "command": plant.command_name, "control_period_s": period,
         "command_limits": command_limits(plant),
         "units": column_units(columns, plant.command_name)}
    if sensors is not None:
        m["sensing"] = plant.sensing.as_meta()
    if meta:
        m.update(meta)
    return Log(columns, m)
