"""BatchEval: the buffer path gives bitwise the values of the DM path."""

import casadi as ca
import numpy as np
import pytest

from lbnmpc import _batch
from lbnmpc._batch import BatchEval
from lbnmpc.plants.chain import pendulum_chain


@pytest.mark.parametrize("use_buffer", [True, False])
def test_sparse_output_and_partial_chunk_match_the_dm_path(monkeypatch, use_buffer):
    monkeypatch.setattr(_batch, "_HAS_BUFFER", use_buffer and _batch._HAS_BUFFER)
    plant = pendulum_chain(3)
    rng = np.random.default_rng(3)
    n = 70  # two full chunks of 32 and a padded one of 6
    xs = rng.uniform(plant.X.lb, plant.X.ub, (n, plant.nx))
    us = rng.uniform(plant.U.lb, plant.U.ub, (n, plant.nu))
    nz, = BatchEval(plant.z, 32)(xs, us)
    sp = plant.z.sparsity_out(0)
    assert nz.shape == (n, sp.nnz()) and sp.nnz() < plant.nx * plant.ntheta
    for k in (0, 33, n - 1):
        ref = np.asarray(plant.z(xs[k], us[k]))
        assert np.array_equal(nz[k], ref[np.array(sp.row()), np.array(sp.get_col())])


def test_two_dense_outputs():
    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [ca.sin(x), x[0] * x[1]])
    pts = np.random.default_rng(0).standard_normal((9, 2))
    a, b = BatchEval(f, 4)(pts)
    assert np.array_equal(a, np.sin(pts)) and np.array_equal(b[:, 0], pts[:, 0] * pts[:, 1])


def test_rejects_matrix_inputs_and_wrong_shapes():
    X = ca.SX.sym("X", 2, 2)
    with pytest.raises(ValueError, match="dense column inputs"):
        BatchEval(ca.Function("g", [X], [ca.trace(X)]), 4)
    x = ca.SX.sym("x", 2)
    ev = BatchEval(ca.Function("h", [x], [2 * x]), 4)
    with pytest.raises(ValueError, match="expected shape"):
        ev(np.zeros((3, 3)))
