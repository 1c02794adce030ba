"""What a limb batch caches and reuses per worker: the chain's structure per model
structure, the plant's MjData made on first use, the kernel writing into the Log's rows,
and the guided chunks of a sweep. Each must give what the uncached path gives, bit for bit."""

from __future__ import annotations

import copy

import mujoco
import numba
import numpy as np
import pytest

from jointlab import experiments
from jointlab.dynamics import limb_chain, rbd
from jointlab.errors import JointlabError
from jointlab.experiments.limbs import robot_of
from jointlab.fast import limb_loop
from jointlab.limbs.loop import JOINT_QUANTITIES, limb_log, log_block
from jointlab.sweep.backends import chunk_bounds

ARM = "arm-tbvc-contact"
SHORT = {"contact_s": 0.5, "rest_s": 0.5}


@pytest.fixture(scope="module")
def robot():
    return robot_of(experiments.get(ARM).resolve({}))


def _same_chain(a: rbd.Chain, b: rbd.Chain) -> bool:
    return all(np.array_equal(x, y) and x.dtype == y.dtype and x.shape == y.shape
               for x, y in zip(a, b, strict=True))


def test_cached_chains_are_chain_from_mujoco_and_differ_with_the_masses(robot):
    """Plants of other masses and payloads share one structure: each cached chain is
    ``chain_from_mujoco``'s of its own model, bit for bit, and two mass scales give two
    chains (the masses and inertias scaled, the kinematics one)."""
    chains = []
    for ms, pl in ((1.0, 0.0), (0.83, 0.0), (1.17, 0.0), (1.0, 2.5)):
        m = robot.plant(mass_scale=ms, payload_kg=pl).model
        ch, key = limb_chain.chain_of(m)
        assert _same_chain(ch, rbd.chain_from_mujoco(m))
        chains.append((ch, key))
    (a, ka), (b, kb), _, (d, kd) = chains
    assert ka == kb == kd  # one structure
    assert not np.array_equal(a.mass, b.mass) and not np.array_equal(a.inertia, b.inertia)
    np.testing.assert_allclose(b.mass, 0.83 * a.mass, rtol=1e-12)
    assert np.array_equal(d.mass[:-1], a.mass[:-1]) and d.mass[-1] == a.mass[-1] + 2.5
    assert not np.array_equal(d.com[-1], a.com[-1])
    a.limited[:] = 0  # a job's chain is its own: the cached structure keeps its limits
    c, _ = limb_chain.chain_of(robot.plant(mass_scale=0.83).model)
    assert _same_chain(c, b) and np.any(c.limited)


def test_a_model_of_another_structure_never_gets_a_cached_chain(robot):
    """Any structural array or option that chain_from_mujoco reads is in the key: a moved
    joint, another gravity, a disabled damper each get their own chain, equal to the
    uncached one."""
    base = robot.plant(mass_scale=1.0).model
    ch0, k0 = limb_chain.chain_of(base)
    edits = [lambda m: m.body_pos.__setitem__((3, 0), m.body_pos[3, 0] + 0.01),
             lambda m: m.opt.gravity.__setitem__(2, -1.62),
             lambda m: setattr(m.opt, "disableflags",
                               m.opt.disableflags | mujoco.mjtDisableBit.mjDSBL_DAMPER),
             lambda m: m.dof_armature.__setitem__(0, 0.5)]
    for edit in edits:
        m = copy.copy(base)
        m.dof_damping[:] = 3.0
        edit(m)
        ch, k = limb_chain.chain_of(m)
        assert k != k0
        assert _same_chain(ch, rbd.chain_from_mujoco(m))
        assert not _same_chain(ch, ch0)
        assert _same_chain(limb_chain.chain_of(m)[0], ch)  # and cached itself
    bad = copy.copy(base)
    bad.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    with pytest.raises(JointlabError, match="integrator"):
        limb_chain.chain_of(bad)


def test_same_kinematics_is_kept_per_pair_of_structures(robot):
    a, ka = limb_chain.chain_of(robot.plant(mass_scale=0.9).model)
    m = copy.copy(robot.plant(mass_scale=1.0).model)
    m.body_pos[2, 1] += 0.02  # other kinematics
    b = rbd.chain_from_mujoco(m)
    assert limb_chain.same_kinematics(a, ka, a, "own") is rbd.same_kinematics(a, a) is True
    assert limb_chain.same_kinematics(a, ka, b, "moved") is False
    assert limb_chain.same_kinematics(a, ka, b, "moved") is False  # from the memo


def test_the_plants_mjdata_is_made_on_first_use_in_the_reset_state(robot):
    """No MjData before a step: the reset state is held as arrays, and the MjData made on
    first use is in it; derived constants (mj_setConst on the shared scratch) are those of
    a fresh MjData of the plant's own model."""
    p = robot.plant(mass_scale=1.3)
    th = np.linspace(-0.3, 0.4, p.n)
    meas = p.reset(th, 0.1 * th, seed=1)
    assert p._data is None
    q, v = p.state_vectors()
    assert np.array_equal(q, th) and np.array_equal(v, 0.1 * th)
    ref = copy.copy(p.model)
    mujoco.mj_setConst(ref, mujoco.MjData(ref))
    for f in ("body_subtreemass", "dof_invweight0", "body_invweight0", "dof_M0"):
        assert np.array_equal(getattr(p.model, f), getattr(ref, f)), f
    d = p.data
    assert np.array_equal(d.qpos, th) and np.array_equal(d.qvel, 0.1 * th)
    again = p.measure()
    for f in ("theta", "theta_dot", "tau"):
        assert np.array_equal(getattr(meas, f), getattr(again, f)), f
    s1 = p.step(np.zeros(p.n))
    p.reset(th, 0.1 * th, seed=1)  # the made MjData is reset with the plant
    assert np.array_equal(p.data.qpos, th)
    s2 = p.step(np.zeros(p.n))
    assert np.array_equal(s1.theta, s2.theta) and np.array_equal(s1.tau, s2.tau)


def test_the_kernel_writes_the_logs_rows_as_the_copy_would_give_them():
    """run_job's Log (the kernel writing into the Log's own rows) equals limb_log on
    arrays of other memory (other strides: a padded block, so a row written to the wrong
    place differs) of the same run: every column, bit for bit. The arrays have the Log
    views' numba types, so the test compiles no second copy of the limb kernel."""
    case = experiments.build_cases(ARM, SHORT).cases[0]
    args = (case.plant, case.controller, case.reference, case.duration, case.disturbance,
            case.x0, case.control_period, case.seed, {"case": case.label})
    log = limb_loop.run_job(limb_loop.prepare(*args))
    job = limb_loop.prepare(*args)
    n, nj = job.t.size, job.plant.n
    nq = len(JOINT_QUANTITIES)
    out = np.full((n, nq + 2, nj + 3), np.nan)[:, 1:nq + 1, 2:nj + 2]
    crow = np.zeros((limb_loop.N_CONTACT + 4, n))[2:limb_loop.N_CONTACT + 2].T
    _b, view, cview = log_block(nj, n)
    assert (numba.typeof(out), numba.typeof(crow)) == (numba.typeof(view), numba.typeof(cview))
    assert out.strides != view.strides
    assert limb_loop.run_limb(*job.args, out, crow, np.zeros(2)) == limb_loop.OK
    ref = limb_log(job.plant, job.t, job.period, job.ref,
                   {q: out[:, k, :] for k, q in enumerate(JOINT_QUANTITIES)}, crow, job.meta)
    assert list(log.columns) == list(ref.columns) and log.meta == ref.meta
    for c in ref.columns:
        assert np.array_equal(log[c], ref[c], equal_nan=True), c
    assert np.any(log["contact_force_n"] > 0)  # the hand held the arm in this run


@pytest.mark.parametrize(("n", "workers"), [(10_000, 2), (1000, 2), (37, 4), (5, 2)])
def test_guided_chunks_cover_the_variants_largest_first(n, workers):
    b = chunk_bounds(n, None, workers)
    assert b[0][0] == 0 and b[-1][1] == n
    assert all(e0 == s1 for (_, e0), (s1, _) in zip(b, b[1:], strict=False))
    sizes = [e - s for s, e in b]
    assert sizes == sorted(sizes, reverse=True) and 1 <= sizes[-1] <= 16
    assert max(sizes) <= 2000 and all(s >= 16 for s in sizes[:-1])
    assert chunk_bounds(n, 7, workers) == [(s, min(n, s + 7)) for s in range(0, n, 7)]
    with pytest.raises(JointlabError, match="chunk_size"):
        chunk_bounds(n, 0, workers)


def _model_arrays(m: mujoco.MjModel) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(m):
        if name.startswith("_"):
            continue
        v = getattr(m, name, None)
        if isinstance(v, np.ndarray):
            out[name] = v.copy()
    out["timestep"] = np.array(m.opt.timestep)
    return out


def test_a_plants_query_model_is_its_own_model_in_every_array(robot):
    """Before its own MjModel exists, a plant's queries run on this thread's copy of the
    compile with its masses loaded (derived constants by mj_setConst): every array of that
    copy equals the plant's own MjModel once made, also after another plant's masses were
    loaded in between; g(q) is the same from both."""
    a = robot.plant(mass_scale=0.87, payload_kg=1.2)
    b = robot.plant(mass_scale=1.19)
    q = np.linspace(-0.5, 0.5, a.n)
    ga = a.gravity_torque(q)  # on the query model (a's masses loaded again after b's)
    shared = _model_arrays(a._query_model())
    assert a._model is None
    own = _model_arrays(a.model)
    assert shared.keys() == own.keys()
    for k in own:
        assert np.array_equal(shared[k], own[k], equal_nan=True), k
    assert np.array_equal(a.gravity_torque(q), ga)  # now on its own model
    assert not np.array_equal(b.gravity_torque(q), ga)
    assert b._model is None and b._data is None
