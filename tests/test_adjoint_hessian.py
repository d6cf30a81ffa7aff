"""The condensed Hessian by the adjoint substitution (lbnmpc.mpc.solvers.adjoint_hessian)
equals the Gram of the numeric condensing, with and without the terminal row's term, on
sparse (the chain) and dense (the arm) blocks; and the rule takes it only for large
sparse blocks."""

from __future__ import annotations

import numpy as np
import pytest

from lbnmpc.design import design
from lbnmpc.design_options import VerifyOptions
from lbnmpc.mpc import LBNMPC
from lbnmpc.mpc.solvers.adjoint_hessian import SPARSE_BLOCK_MIN, sparse_steps


@pytest.fixture(scope="module")
def chain():
    from lbnmpc.plants.chain import pendulum_chain

    p = pendulum_chain(5)
    return design(p, 10.0 * np.eye(p.nx), np.eye(p.nu), 8,
                  verification=VerifyOptions(verify=False))


def _cores(d, **kw):
    out = {}
    for sparse in (False, True):
        c = LBNMPC(d, solver="sqp-condensed", jit=False, solver_options={"sparse": sparse},
                   **kw)
        out[sparse] = c.solver.function
    assert out[False].sparse is None and out[True].sparse is not None
    return out


def _qp(core, z, p, lam):
    core.lin.arg[0][:], core.lin.arg[1][:], core.lin.arg[2][:] = z, p, lam
    core.lin()
    core._qp_data(lam)
    return core.Hq.copy(), core.Aq.copy(), core.grad.copy()


@pytest.mark.parametrize("which", ["chain", "arm"])
@pytest.mark.parametrize("terminal", [0.0, 3.0])
def test_adjoint_hessian_equals_the_gram(which, terminal, chain, arm_design):
    d = chain if which == "chain" else arm_design
    cores = _cores(d, soft="terminal")
    rng = np.random.default_rng(4)
    ref = cores[False]
    z = 0.3 * rng.standard_normal(ref.nz)
    p = np.asarray(LBNMPC(d, jit=False).parameters(
        d.plant.x_e + 0.1, d.plant.theta_nominal, *LBNMPC(d, jit=False).reference.window(
            0, d.N), d.plant.x_e), float)
    lam = np.zeros(ref.nc)
    if ref.i_row_term >= 0:
        lam[ref.i_row_term] = terminal
    elif terminal:
        pytest.skip("no terminal row")
    H0, A0, g0 = _qp(ref, z, p, lam)
    H1, A1, g1 = _qp(cores[True], z, p, lam)
    scale = np.abs(H0).max()
    np.testing.assert_allclose(H1, H0, rtol=0, atol=1e-12 * scale)
    np.testing.assert_array_equal(A1, A0)
    np.testing.assert_allclose(g1, g0, rtol=0, atol=1e-12 * np.abs(g0).max())
    assert np.array_equal(H1, H1.T)
    # not vacuous: the trajectories' curvature dominates the constant part
    assert np.abs(H0 - ref.Hzz).max() > 1e-3 * scale


def test_the_terminal_term_enters(chain):
    core = _cores(chain, soft="terminal")[True]
    if core.i_row_term < 0:
        pytest.skip("no terminal row")
    rng = np.random.default_rng(5)
    z = 0.3 * rng.standard_normal(core.nz)
    p = np.zeros(core.n_p)
    lam = np.zeros(core.nc)
    H_off = _qp(core, z, p, lam)[0]
    lam[core.i_row_term] = 3.0
    assert np.abs(_qp(core, z, p, lam)[0] - H_off).max() > 1e-6


def test_the_closed_loop_is_the_same(chain):
    from lbnmpc.simulation import simulate

    x0 = np.concatenate([0.3 * np.cos(np.arange(5)), np.zeros(5)])
    runs = [simulate(LBNMPC(chain, solver="sqp-condensed", jit=False, soft="terminal",
                            solver_options={"sparse": s}), x0, 15) for s in (False, True)]
    np.testing.assert_allclose(runs[1].u, runs[0].u, rtol=0, atol=1e-9)


def test_the_rule_takes_large_sparse_blocks_only(chain):
    core = LBNMPC(chain, solver="sqp-condensed", jit=False).solver.function
    assert core.sparse is None      # the chain's 10 × 10 blocks: the Gram
    n = int(np.ceil(np.sqrt(SPARSE_BLOCK_MIN)))
    blk = (slice(0, n), slice(0, n), slice(0, 3), slice(0, 1), slice(0, n * n), (n, n),
           slice(0, n), (n, 1), None)
    band = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= 1
    assert sparse_steps([blk], np.where(band.ravel(), 0, 7), pad=7)
    assert not sparse_steps([blk], np.zeros(n * n, int), pad=7)        # dense
    small = (*blk[:5], (n // 2, n // 2), *blk[6:])
    assert not sparse_steps([small], np.where(band[:n // 2, :n // 2].ravel(), 0, 7), pad=7)
    assert sparse_steps([small], np.zeros(n * n // 4, int), pad=7, force=True)
