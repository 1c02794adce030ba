"""Speed of jointlab's compiled loop, batch and sweeps, each beside its alternative in one run.

    python bench/bench_speed.py [--quick] [--mc-samples N] [--no-ray] [--out FILE]

Prints one JSON object. (1) one 10 s hyd-step loop (the 0.1 rad step up, K_pos = 4500,
K_vel = 250, K_od = 1700, gravity compensation) on the paper plant: jointlab's compiled
loop, its Python ``simulate`` (the reference trajectory), python-control's
``input_output_response`` on the same loop, MuJoCo computing the limb's dynamics each period
with the controller and the actuator's torque state in a Python loop, and scipy's ``dlsim`` on
the closed-loop matrices (linear plant, so compared with jointlab on
``hydraulic-paper-linear``); (2) 10,000 (K_pos, K_vel) pairs x 1 s: the SIMD lanes path
(``jointlab.fast.lanes``, theta only) and the exact parallel kernel (full logs, bit-identical)
against a plain Python loop of ``simulate`` (timed on a subset and scaled); (3) a Monte
Carlo of hyd-step over +-20 % mass, +-50 % leakage, +-30 % valve gain on the local backend
and on a local Ray (margins left out). Every time is the best of several calls (3 for the
slow alternatives, more for jointlab's), taken after a warm-up; the
numba compile time (empty cache) and the cache load time are reported apart.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np
from timing import best  # bench/timing.py (this script's folder is on the path)


def _step_case(plant: str, duration: float):
    from jointlab import experiments

    # ideal sensors: the loops it is compared with (python-control, MuJoCo, dlsim) have none
    built = experiments.build_cases("hyd-step", {"plant": plant, "settle_s": duration - 0.2,
                                                 "sensing": "ideal"})
    return built.params, built.cases[0]  # the step up


def single_loop(repeat: int) -> dict:
    import control
    import mujoco
    from scipy import signal

    from jointlab.experiments import simulate_case
    from jointlab.fast import hydraulic as fh
    from jointlab.fast import prepare, run_jobs
    from jointlab.signals import JointState, Reference

    p, case = _step_case("hydraulic-paper", 10.0)
    ref_log = simulate_case(case)
    n = len(ref_log)
    th_ref = ref_log["theta"]
    res: dict = {"control_steps": n, "plant": "hydraulic-paper"}

    # jointlab compiled: the kernel alone, and simulate_fast's whole call (prepare + Log)
    job = prepare(case.plant, case.controller, case.reference, case.duration, case.disturbance,
                  case.x0)
    out = np.empty((7, n))
    empty = np.zeros((0, 4))

    def kernel():
        fh.run_loop(job.kind, job.plant_vec, job.ctrl_vec, job.sense_vec, job.x0.copy(), job.ref,
                    1, job.te, empty, job.noise, out)

    kernel()
    t_fast = best(kernel, repeat * 20)
    t_call = best(lambda: run_jobs([prepare(case.plant, case.controller, case.reference,
                                             case.duration, None, case.x0)]), repeat * 5)
    fast_th = run_jobs([job])[0]["theta"]
    t_py = best(lambda: simulate_case(case), 3)

    # python-control: the same loop as one discrete nonlinear system
    ctrl, pv = case.controller, job.plant_vec
    step_py = case.plant.core  # the plant's own period (pure Python)

    def upd(t, x, u, params):
        cmd = ctrl.step(JointState(x[0], x[1], x[2]), Reference(u[0], 0.0, 0.0, 0.0))
        th, om, tau, _ = step_py(pv, x[0], x[1], x[2], cmd.u, 0.0)
        return np.array([th, om, tau])

    sys_cl = control.nlsys(upd, None, inputs=1, states=3, outputs=3, dt=p_dt(case))
    T = ref_log["t"]
    x0 = [ref_log["theta"][0], ref_log["theta_dot"][0], ref_log["tau"][0]]
    holder = {}

    def pc():
        holder["r"] = control.input_output_response(sys_cl, T, ref_log["theta_ref"], x0)

    t_pc = best(pc, 3)
    pc_th = np.asarray(holder["r"].outputs)[0]

    # MuJoCo: the limb's forward dynamics per period; controller + torque state in Python
    pp = case.plant.params
    length = 0.5
    mass = pp.mgl_nm / (9.81 * length)
    ic = pp.inertia_kgm2 - mass * length**2
    xml = f"""<mujoco><option timestep="{pp.dt}" gravity="0 0 -9.81" integrator="Euler"/>
      <worldbody><body name="limb"><joint name="hip" type="hinge" axis="0 1 0"
      damping="{pp.viscous_nms_per_rad!r}"/><inertial pos="0 0 {-length}" mass="{mass!r}"
      diaginertia="{ic!r} {ic!r} {ic!r}"/></body></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    r_th = ref_log["theta_ref"]
    dt = pp.dt
    a2d3, d2, ak = pp.a2d3_nm_per_rad, pp.d2_per_s, pp.ak_ctrl_nm_per_s

    def mj():
        th, om, tau = x0
        ths = np.empty(n)
        for k in range(n):
            ths[k] = th
            cmd = ctrl.step(JointState(th, om, tau), Reference(float(r_th[k]), 0.0, 0.0, 0.0))
            data.qpos[0] = th
            data.qvel[0] = om
            data.qfrc_applied[0] = tau
            mujoco.mj_forward(model, data)
            acc = data.qacc[0]
            tau, om, th = tau + dt * (-a2d3 * om - d2 * tau + ak * cmd.u), om + dt * acc, \
                th + dt * om
        holder["mj"] = ths

    t_mj = best(mj, 3)

    # scipy dlsim on the closed-loop matrices of the linear plant (hydraulic-paper-linear)
    pl, case_l = _step_case("hydraulic-paper-linear", 10.0)
    lin_log = simulate_case(case_l)
    job_l = prepare(case_l.plant, case_l.controller, case_l.reference, case_l.duration,
                    None, case_l.x0)
    lin_fast = run_jobs([job_l])[0]["theta"]
    A_cl, B_cl = _closed_loop(case_l)
    U = np.column_stack([lin_log["theta_ref"], np.ones(n)])
    X0 = [lin_log["theta"][0], lin_log["theta_dot"][0], lin_log["tau"][0]]
    dl_sys = (A_cl, B_cl, np.eye(3), np.zeros((3, 2)), dt)
    holder2 = {}
    t_dl = best(lambda: holder2.update(r=signal.dlsim(dl_sys, U, x0=X0)), repeat)
    dl_th = holder2["r"][2][:, 0]
    t_fast_l = best(lambda: fh.run_loop(job_l.kind, job_l.plant_vec, job_l.ctrl_vec,
                                         job_l.sense_vec, job_l.x0.copy(), job_l.ref, 1,
                                         job_l.te, empty, job_l.noise, out),
                     repeat * 20)

    res.update({
        "jointlab_fast_s": t_fast, "jointlab_fast_steps_per_s": n / t_fast,
        "jointlab_simulate_fast_call_s": t_call,
        "jointlab_python_simulate_s": t_py,
        "python_control_input_output_response_s": t_pc,
        "mujoco_python_loop_s": t_mj,
        "scipy_dlsim_s": t_dl, "jointlab_fast_linear_plant_s": t_fast_l,
        "ratio_vs_python_control": t_pc / t_fast, "ratio_vs_mujoco": t_mj / t_fast,
        "ratio_vs_dlsim": t_dl / t_fast_l, "ratio_vs_python_simulate": t_py / t_fast,
        "max_abs_dev_rad": {
            "jointlab_fast": float(np.abs(fast_th - th_ref).max()),
            "python_control": float(np.abs(pc_th - th_ref).max()),
            "mujoco": float(np.abs(holder["mj"] - th_ref).max()),
            "scipy_dlsim_vs_jointlab_linear": float(np.abs(dl_th - lin_log["theta"]).max()),
            "jointlab_fast_linear": float(np.abs(lin_fast - lin_log["theta"]).max())},
    })
    return res


def p_dt(case) -> float:
    return float(case.plant.dt)


def _closed_loop(case) -> tuple[np.ndarray, np.ndarray]:
    """x' = A_cl x + B_cl [theta_ref, 1] for the linear plant under the hyd-step stack
    (gravity compensation linearised at the start angle; its sin/cos terms are ~1e-15 on
    this plant, whose gravity is linear)."""
    from jointlab.plants import hydraulic_paper as hp

    plant, ctrl = case.plant, case.controller
    pv = plant.vector  # the linear plant's own vector (layout hp.P_A...)
    A = pv[hp.P_A:hp.P_A + 9].reshape(3, 3)
    B = pv[hp.P_BV:hp.P_BV + 3]
    x_op, u_op = pv[hp.P_XOP:hp.P_XOP + 3], pv[hp.P_UOP]
    pv_law, g_law = ctrl.torque.laws
    g = g_law.model
    th0 = case.x0.theta
    g1 = g.c_sin * math.cos(th0) - g.c_cos * math.sin(th0) + g.c_lin
    g0 = g(th0) - g1 * th0
    kt, kod = ctrl.k_torque, ctrl.feedforward[0].k_od
    # u = Kx x + kr r + u0
    Kx = np.array([-kt * (pv_law.k_pos - g1), -kt * pv_law.k_vel + kod, -kt])
    kr, u0 = kt * pv_law.k_pos, kt * g0
    A_cl = A + np.outer(B, Kx)
    c = -A @ x_op + B * (u0 - u_op) + x_op
    return A_cl, np.column_stack([B * kr, c])


def gain_batch(pairs: int, python_subset: int, repeat: int) -> dict:
    from jointlab.experiments import simulate_case
    from jointlab.experiments.hydraulic_common import controller
    from jointlab.fast import hydraulic as fh
    from jointlab.fast import prepare, run_jobs

    p, case = _step_case("hydraulic-paper", 1.0)
    side = int(round(math.sqrt(pairs)))
    kp = np.linspace(1000.0, 20000.0, side)
    kv = np.linspace(50.0, 500.0, side)
    grid = [(a, b) for a in kp for b in kv]
    t0 = time.perf_counter()
    ctrls = [controller(dict(p, k_pos=a, k_vel=b), position=True) for a, b in grid]
    jobs = [prepare(case.plant, c, case.reference, case.duration, None, case.x0)
            for c in ctrls]
    t_prep = time.perf_counter() - t0
    n = len(jobs[0].t)
    block = 1000
    out = np.empty((block, 7, n))
    status = np.empty(block, dtype=np.int64)
    blocks = []
    for s in range(0, len(jobs), block):
        sel = jobs[s:s + block]
        blocks.append((np.zeros(len(sel), dtype=np.int64), np.stack([j.plant_vec for j in sel]),
                       np.stack([j.ctrl_vec for j in sel]), np.stack([j.x0 for j in sel]),
                       sel[0].ref[None], np.zeros(len(sel), dtype=np.int64), sel[0].te[None],
                       np.zeros((1, n, 4)), np.full(len(sel), -1, dtype=np.int64),
                       np.stack([j.sense_vec for j in sel]), sel[0].noise[None]))

    def kernel():
        for b in blocks:
            m = len(b[0])
            fh.run_loops(b[0], b[1], b[2], b[9], b[3].copy(), b[4], b[5], 1, b[6], b[5], b[7],
                         b[8], b[10], b[5], out[:m], status[:m])

    kernel()
    t_kernel = best(kernel, repeat)
    from jointlab.fast.lanes import pack, run

    lane_args = pack(jobs)
    lane_out = np.empty((n, len(jobs)))
    fma_out = np.empty((n, len(jobs)))
    lane_status = np.empty(len(jobs), dtype=np.int64)

    def lanes():
        run(*lane_args, lane_out, lane_status)

    def lanes_fma():
        run(*lane_args, fma_out, lane_status, contract=True)

    lanes()
    lanes_fma()
    t_lanes = best(lanes, 3 * repeat)  # ~20 ms a call: more tries against the noise
    t_fma = best(lanes_fma, 3 * repeat)
    t_jobs = best(lambda: run_jobs(jobs[:block]), max(1, repeat // 2)) * len(jobs) / block
    rng = np.random.default_rng(0)
    idx = rng.choice(len(grid), size=python_subset, replace=False)
    dev = 0.0
    t0 = time.perf_counter()
    logs = []
    for i in idx:
        c = case.__class__(case.label, case.plant, ctrls[i], case.reference, case.duration,
                           None, case.x0)
        logs.append(simulate_case(c))
    t_py = (time.perf_counter() - t0) / python_subset * len(grid)
    fast_logs = run_jobs([jobs[i] for i in idx])
    dev_lanes = dev_fma = 0.0
    for i, a, b in zip(idx, logs, fast_logs, strict=True):
        dev = max(dev, float(np.abs(a["theta"] - b["theta"]).max()))
        dev_lanes = max(dev_lanes, float(np.abs(a["theta"] - lane_out[:, i]).max()))
        dev_fma = max(dev_fma, float(np.abs(a["theta"] - fma_out[:, i]).max()))
    # every lane, against the exact kernel's theta (bit-identical to simulate)
    dev_lanes_all = dev_fma_all = 0.0
    for s0, b in zip(range(0, len(jobs), block), blocks, strict=True):
        m = len(b[0])
        fh.run_loops(b[0], b[1], b[2], b[3].copy(), b[4], b[5], 1, b[6], b[5], b[7], b[8],
                     out[:m], status[:m])
        exact_theta = out[:m, 0, :].T
        dev_lanes_all = max(dev_lanes_all, float(np.abs(exact_theta - lane_out[:, s0:s0 + m])
                                                 .max()))
        dev_fma_all = max(dev_fma_all, float(np.abs(exact_theta - fma_out[:, s0:s0 + m])
                                             .max()))
    steps = len(grid) * n
    return {"pairs": len(grid), "steps_each": n, "joint_steps": steps,
            "lanes_s": t_lanes, "lanes_joint_steps_per_s": steps / t_lanes,
            "lanes_fma_s": t_fma, "lanes_fma_joint_steps_per_s": steps / t_fma,
            "lanes_max_abs_dev_rad_vs_exact_all_pairs": dev_lanes_all,
            "lanes_fma_max_abs_dev_rad_vs_exact_all_pairs": dev_fma_all,
            "exact_kernel_s": t_kernel, "exact_kernel_joint_steps_per_s": steps / t_kernel,
            "exact_with_logs_s": t_jobs, "prepare_s": t_prep,
            "numba_threads": int(__import__("numba").get_num_threads()),
            "python_loop_s_scaled": t_py, "python_loop_measured_on": python_subset,
            "ratio_lanes_vs_python_loop": t_py / t_lanes,
            "ratio_exact_vs_python_loop": t_py / t_kernel,
            "max_abs_dev_rad_vs_python": {"exact": dev, "lanes": dev_lanes,
                                          "lanes_fma": dev_fma}}


def monte_carlo(samples: int, ray: bool) -> dict:
    from jointlab.sweep import build_variants, run_sweep

    pert = ["mass_scale=0.2", "leakage_scale=0.5", "valve_gain_scale=0.3"]
    variants, keys = build_variants("hyd-step", perturb=pert, samples=samples, seed=0)
    out: dict = {"samples": samples, "perturb": pert, "margins": False}
    for backend in ("local", "ray") if ray else ("local",):
        t0 = time.perf_counter()
        df = run_sweep("hyd-step", variants, backend=backend, workers=2, margins=False,
                       keys=keys)
        out[backend] = {"wall_s": time.perf_counter() - t0,
                        "fraction_t90_claim": float(df["claim_t90_s"].mean()),
                        "fraction_all_step_claims": float(df["claims_hold"].mean()),
                        "diverged": int(df["diverged"].sum())}
        out.setdefault("_tables", []).append(df)
    tabs = out.pop("_tables")
    if len(tabs) == 2:
        out["ray_table_equals_local"] = bool(tabs[0].equals(tabs[1]))
    return out


def compile_times() -> dict:
    """First use of the kernels in a fresh process: with an empty numba cache (compile) and
    with the cache this run left (load)."""
    import tempfile

    code = ("import time; t=time.perf_counter(); import jointlab.experiments.hydraulic;"
            "from jointlab.fast import simulate_fast; from jointlab import experiments as E;"
            "c=E.build_cases('hyd-step').cases[0];"
            "t1=time.perf_counter(); simulate_fast(c.plant,c.controller,c.reference,"
            "c.duration,None,c.x0); print(time.perf_counter()-t1)")
    res = {}
    with tempfile.TemporaryDirectory() as d:
        for label, env in (("compile_s", {"NUMBA_CACHE_DIR": d}),
                           ("cache_load_s", {"NUMBA_CACHE_DIR": d})):
            r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                               env={**os.environ, **env}, check=True)
            res[label] = float(r.stdout.strip().splitlines()[-1])
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    ap.add_argument("--mc-samples", type=int, default=None)
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    ap.add_argument("--prefer-512", action="store_true", help="let LLVM use 512-bit vectors "
                    "(AVX-512 hosts; by default it prefers 256): re-runs this script with "
                    "NUMBA_CPU_FEATURES = host features + '-prefer-256-bit'")
    a = ap.parse_args()
    if a.prefer_512 and "NUMBA_CPU_FEATURES" not in os.environ:
        import llvmlite.binding as ll

        feats = ll.get_host_cpu_features().flatten() + ",-prefer-256-bit"
        os.execve(sys.executable, [sys.executable, *sys.argv],
                  {**os.environ, "NUMBA_CPU_FEATURES": feats})
    import jointlab.experiments.hydraulic  # noqa: F401

    load0 = os.getloadavg()
    res = {"command": "python bench/bench_speed.py" + (" --quick" if a.quick else "")
           + (" --prefer-512" if a.prefer_512 else ""),
           "cpu_count": os.cpu_count(), "loadavg_before": load0}
    from importlib.metadata import PackageNotFoundError, version

    vers = {}
    for pkg in ("numba", "numpy", "control", "scipy", "mujoco", "ray"):
        try:
            vers[pkg] = version(pkg)
        except PackageNotFoundError:
            vers[pkg] = None
    res["versions"] = vers
    res["numba"] = compile_times()
    res["single_10s_loop"] = single_loop(repeat=2 if a.quick else 5)
    res["gain_batch"] = gain_batch(1024 if a.quick else 10000, 10 if a.quick else 40,
                                   repeat=2 if a.quick else 3)
    res["monte_carlo"] = monte_carlo(a.mc_samples or (2000 if a.quick else 100_000),
                                     ray=not a.no_ray)
    s, b, m = res["single_10s_loop"], res["gain_batch"], res["monte_carlo"]
    res["targets"] = {
        "single_loop_ge_10M_steps_per_s": s["jointlab_fast_steps_per_s"] >= 1e7,
        "ge_500x_python_control": s["ratio_vs_python_control"] >= 500,
        "ge_20x_mujoco_python_loop": s["ratio_vs_mujoco"] >= 20,
        "batch_ge_500M_joint_steps_per_s": b["lanes_joint_steps_per_s"] >= 5e8
        and b["lanes_max_abs_dev_rad_vs_exact_all_pairs"] <= 1e-9,
        "batch_fma_ge_500M_joint_steps_per_s": b["lanes_fma_joint_steps_per_s"] >= 5e8
        and b["lanes_fma_max_abs_dev_rad_vs_exact_all_pairs"] <= 1e-9,
        "all_agree_1e-9_rad": max([*s["max_abs_dev_rad"].values(),
                                   *b["max_abs_dev_rad_vs_python"].values(),
                                   b["lanes_max_abs_dev_rad_vs_exact_all_pairs"]]) <= 1e-9,
        "monte_carlo_local_lt_60_s": m["local"]["wall_s"] < 60.0,
    }
    res["loadavg_after"] = os.getloadavg()
    text = json.dumps(res, indent=2)
    if a.out:
        with open(a.out, "w", encoding="utf-8") as f:
            f.write(text)
    print(text)


if __name__ == "__main__":
    main()
