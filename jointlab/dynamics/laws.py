"""The single joint's torque-loop laws and sensors compiled as written (numba), shared.

The compiled single-joint TBVC loop (``jointlab.fast.electric``) and the limb's per-joint
cores (``jointlab.dynamics.joints``) both call these: ``control.laws``' TBVC and LLTC parts,
``control.tbvc.tbvc_update`` over them, and ``sensing.sample`` (units as in their sources:
rad, rad/s, N m, A, s).
"""

from __future__ import annotations

import numba

from jointlab import sensing as sensing_mod
from jointlab.control import laws
from jointlab.control import tbvc as tb
from jointlab.jit.cache import rebind

#: the TBVC / LLTC laws, compiled as written (the controller's period inlined into the
#: loops: called, it costs a loop ~15 %)
LAW_PARTS = {n: numba.njit(getattr(laws, n)) for n in (
    "tbvc_signed_tau_des", "tbvc_kd", "active_damping", "lltc_gain_scale", "pi_step")}
tbvc_step = numba.njit(rebind(laws.tbvc_step, LAW_PARTS))
torque_rate_step = numba.njit(laws.torque_rate_step)
tbvc_update = numba.njit(inline="always")(rebind(
    tb.tbvc_update, {"tbvc_step": tbvc_step, "torque_rate_step": torque_rate_step}))
quantise = numba.njit(sensing_mod.quantise)
sense = numba.njit(rebind(sensing_mod.sense, {"quantise": quantise}))
sample = numba.njit(rebind(sensing_mod.sample, {"sense": sense}))
