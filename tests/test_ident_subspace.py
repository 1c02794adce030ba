"""The N4SID comparison fit (``jointlab.ident.subspace``, the ``nfoursid`` package): on an
open-loop record of a known structured model it finds the delay and reads the structured
parameters back in the measured state's coordinates."""

from __future__ import annotations

import numpy as np
import pytest

from jointlab.errors import JointlabError
from jointlab.ident.logs import Record
from jointlab.ident.structured import params_from_matrices
from jointlab.ident.subspace import fit_n4sid
from jointlab.plants.hydraulic_paper import PAPER_A, PAPER_B, PAPER_T

pytest.importorskip("nfoursid")


def _model() -> tuple[np.ndarray, np.ndarray]:
    """The paper's model with a stiffer gravity term (2000 N m/rad): a record that keeps
    its mean (the fit removes the means; a wandering angle would not give them)."""
    A, B = np.array(PAPER_A, float), np.asarray(PAPER_B, float).ravel()
    A[1, 0] = -PAPER_T * 2000.0 / (PAPER_T / A[1, 2])
    return A, B


def _record(n: int = 3000, delay: int = 1, noise: float = 0.0) -> Record:
    rng = np.random.default_rng(3)
    A, B = _model()
    u = 2000.0 * rng.standard_normal(n)
    x = np.zeros(3)
    xs = np.empty((n, 3))
    for k in range(n):
        xs[k] = x
        x = A @ x + B * u[max(k - delay, 0)]  # as jointlab.ident.structured.delayed
    xs += noise * rng.standard_normal(xs.shape) * xs.std(axis=0)
    t = np.arange(n) * PAPER_T
    return Record(t, xs[:, 0], xs[:, 1], xs[:, 2], u, PAPER_T, 1.0, {}, {})


def test_n4sid_recovers_the_structure_of_an_open_loop_record():
    rec = _record()
    r = fit_n4sid(rec, (0, 1, 2))
    A, B = _model()
    truth = params_from_matrices(A, B, PAPER_T, float(np.mean(rec.theta)))
    assert r.delay == 1
    assert min(r.delay_costs, key=r.delay_costs.get) == 1
    for k in ("inertia_kgm2", "gravity_stiffness_nm_per_rad", "d1_per_s", "d2_per_s",
              "a2d3_nm_per_rad", "ak_nm_per_s"):
        # noise-free data: within 0.5 % (a k is read 0.13 % low: nfoursid's A at 15 block
        # rows is not exact even here, and B is fitted given A)
        assert r.model.params[k] == pytest.approx(truth[k], rel=5e-3), k
    # the structure's fixed entries come out as the structure has them on exact data
    assert abs(r.unstructured["A20"]) < 1e-3 * abs(A[2, 1])
    assert all(np.isnan(v) for v in r.model.stderr.values())


def test_n4sid_needs_a_reference_column_for_the_two_stage_fit():
    with pytest.raises(JointlabError, match="u_exc"):
        fit_n4sid(_record(600), 1, reference="u_exc")
    with pytest.raises(JointlabError, match="form"):
        fit_n4sid(_record(600), 1, form="rk4")
