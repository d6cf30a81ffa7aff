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
from lbnmpc.mpc.solvers.adjoint_hessian import SPARSE_BLOCK_MIN, takes_adjoint


@pytest.fixture(scope="module")
def chain():
    from lbnmpc.plants.chain import pendulum_chain

    p = pendulum_chain(5)
    return design(p, 10.0 * np.eye(p.nx), np.eye(p.nu), 8,
                  verification=VerifyOptions(verify=False))


def _cores(d, **kw):
    out = {}
    for sparse in (False, True):
        c = LBNMPC(d, solver="sqp-condensed", jit=False, solver_options={"adjoint_hessian": sparse},
                   **kw)
        out[sparse] = c.solver.function
    assert out[False].adjoint is None and out[True].adjoint is not None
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
                            solver_options={"adjoint_hessian": s}), x0, 15) for s in (False, True)]
    np.testing.assert_allclose(runs[1].u, runs[0].u, rtol=0, atol=1e-9)


def test_the_rule_takes_large_sparse_blocks_only(chain):
    core = LBNMPC(chain, solver="sqp-condensed", jit=False).solver.function
    assert core.adjoint is None      # the chain's 10 × 10 blocks: the Gram
    n = int(np.ceil(np.sqrt(SPARSE_BLOCK_MIN)))
    blk = (slice(0, n), slice(0, n), slice(0, 3), slice(0, 1), slice(0, n * n), (n, n),
           slice(0, n), (n, 1), None)
    band = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= 1
    assert takes_adjoint([blk], np.where(band.ravel(), 0, 7), pad=7)
    assert not takes_adjoint([blk], np.zeros(n * n, int), pad=7)        # dense
    small = (*blk[:5], (n // 2, n // 2), *blk[6:])
    assert not takes_adjoint([small], np.where(band[:n // 2, :n // 2].ravel(), 0, 7), pad=7)
    assert takes_adjoint([small], np.zeros(n * n // 4, int), pad=7, force=True)


def _synthetic(rng, n_sub=2, nx=3, N=3, nu_sub=(1, 2)):
    """Blocks laid out as the core lays them out, for ``n_sub`` decoupled subsystems (one
    block per subsystem and stage: a subsystem's first column is past 0), with sparse
    random state blocks and dense input blocks; S by the core's forward substitution."""
    from lbnmpc.mpc.solvers.condensing import batched_runs, step_views

    nu = sum(nu_sub)
    nz, ny = N * nu, n_sub * nx * (N + 1)
    u_off = np.cumsum((0, *nu_sub))
    blocks, e_vals, f_vals = [], [], []
    e_off = f_off = 0
    crange = {}
    row = lambda k, s: (k * n_sub + s) * nx       # noqa: E731  (y: stage by stage)
    for s in range(n_sub):
        crange[(0, s)] = (nz, 0)
    for k in range(N):
        for s in range(n_sub):
            zc = np.arange(k * nu + u_off[s], k * nu + u_off[s + 1])
            plo, phi = crange[(k, s)]
            lo, hi = min(plo, zc[0]), max(phi, zc[-1] + 1)
            crange[(k + 1, s)] = (lo, hi)
            E = rng.standard_normal((nx, nx)) * (rng.random((nx, nx)) < 0.5)
            F = rng.standard_normal((nx, zc.size))
            blocks.append((slice(row(k + 1, s), row(k + 1, s) + nx),
                           slice(row(k, s), row(k, s) + nx), slice(lo, hi),
                           slice(int(zc[0]) - lo, int(zc[-1]) + 1 - lo),
                           slice(e_off, e_off + nx * nx), (nx, nx),
                           slice(f_off, f_off + F.size), F.shape, None))
            e_vals.append(E.ravel())
            f_vals.append(F.ravel())
            e_off += nx * nx
            f_off += F.size
    Eb, Fb = np.concatenate(e_vals), np.concatenate(f_vals)
    pad = Eb.size + Fb.size
    e_map = np.where(Eb != 0, 0, pad)
    f_map = np.zeros(Fb.size, int)
    S = np.zeros((ny, nz))
    for E, Sp, out, oz, F in (step_views(S, Eb, Fb, r) for r in batched_runs(blocks)):
        if E is not None:
            np.matmul(E, Sp, out=out)
        np.add(oz, F, out=oz)
    return blocks, e_map, f_map, pad, S, Eb, Fb


@pytest.mark.parametrize("seed", range(4))
def test_adjoint_hessian_on_blocks_past_the_first_input_and_a_coupling_cost(seed):
    """Decoupled subsystems whose cost couples them (a subsystem's blocks start past
    column 0): the case a column range of the blocks' own would get wrong."""
    import scipy.sparse as sp

    from lbnmpc.mpc.solvers.adjoint_hessian import AdjointHessian

    rng = np.random.default_rng(seed)
    blocks, e_map, f_map, pad, S, Eb, Fb = _synthetic(rng)
    assert any(b[2].start > 0 for b in blocks)
    ny, nz = S.shape
    G = rng.standard_normal((ny, ny)) * (rng.random((ny, ny)) < 0.2)
    C = G @ G.T
    T = rng.standard_normal((2, ny))
    Ct = T.T @ T
    Hzz = np.diag(rng.random(nz))
    ah = AdjointHessian(blocks, e_map, f_map, pad, S, Eb, Fb, sp.csr_matrix(C),
                        sp.csr_matrix(Ct))
    for lam_t in (0.0, 2.5):
        H = np.zeros((nz, nz))
        ah.hessian(Hzz, lam_t, H)
        want = Hzz + S.T @ (C + lam_t * Ct) @ S
        np.testing.assert_allclose(H, want, rtol=0, atol=1e-10 * np.abs(want).max())
