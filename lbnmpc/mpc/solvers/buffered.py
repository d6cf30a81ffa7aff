"""CasADi Functions called through their buffer interface, and resetting what they keep.

A plain ``Function.__call__`` converts every numpy argument to a DM, which on problems this
small costs more than the solve itself (``benchmarks/bench_mpc.py`` times the step).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .process import quiet_c_stdout

# the solver objects reset_solver looks into live in this package's modules
_PACKAGE = __name__.rsplit(".", 1)[0]


class Buffered:
    """A CasADi Function called through its buffer interface.

    Inputs and outputs live in preallocated numpy arrays (the nonzeros of each
    argument); ``Function.__call__`` instead converts every numpy argument to a DM, which
    costs more than the arithmetic here (``benchmarks/bench_mpc.py`` times the step). Public
    because the controller uses it for its own helper functions (rollouts, Lemma 1's
    candidate, the constraint check).

    Parameters
    ----------
    fn : casadi.Function
        The function; ``arg[i]`` / ``res[i]`` hold the nonzeros of its input / output i,
        ``i_in`` / ``i_out`` map their names to indices.
    remake : callable, optional
        Builds an equal Function with fresh memories, for :meth:`renew` (QP solvers).
    """

    def __init__(self, fn: ca.Function, remake: Any = None) -> None:
        self.fn = fn
        #: builds an equal Function with fresh memories, for :meth:`renew` (QP solvers)
        self.remake = remake
        self.arg = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.i_in = {fn.name_in(i): i for i in range(fn.n_in())}
        self.i_out = {fn.name_out(i): i for i in range(fn.n_out())}
        self.buf, self._call = fn.buffer()
        for i, x in enumerate(self.arg):
            self.buf.set_arg(i, memoryview(x))
        for i, x in enumerate(self.res):
            self.buf.set_res(i, memoryview(x))

    def link_arg(self, i: int, array: NDArray) -> None:
        """Read input ``i`` from ``array`` (e.g. another function's output buffer).

        Parameters
        ----------
        i : int
            The input's index.
        array : ndarray
            The array to read it from (kept, not copied).
        """
        self.arg[i] = array
        self.buf.set_arg(i, memoryview(array))

    def rebind(self) -> None:
        """Point the buffer at the arrays again (a few µs).

        CasADi 3.8's hpipm plugin called through a buffer writes its outputs only on the
        first call (later calls leave ``res`` untouched, so an SQP would repeat its first
        step); re-setting the pointers before each call makes it write them.
        """
        for i, x in enumerate(self.arg):
            self.buf.set_arg(i, memoryview(x))
        for i, x in enumerate(self.res):
            self.buf.set_res(i, memoryview(x))

    def renew(self) -> None:
        """A fresh CasADi memory on the same arrays (what a solver keeps between calls —
        qpOASES's working set, for one — is forgotten, so a reset run repeats bit for bit).
        """
        if self.remake is not None:
            # A new memory of the same Function is not enough: CasADi hands released
            # memories out again, so from the third run on qpOASES hot-started from an
            # earlier run's working set. A new Function has only fresh memories.
            self.fn = self.remake()
        elif "External" in self.fn.class_name():
            return  # compiled code keeps no solver state between calls; a second memory of
            # a loaded library is not supported by CasADi's buffer (it crashed)
        self.buf, self._call = self.fn.buffer()
        self.rebind()

    def __call__(self) -> None:
        """Evaluate: read ``arg``, write ``res``."""
        self._call()



    def stats(self) -> dict[str, Any]:
        """The statistics of the last call (solvers: ``return_status``, ...).

        Returns
        -------
        dict
        """
        return dict(self.buf.stats())


def buffered_conic(name: str, plugin: str, sparsity: dict[str, Any],
                    opts: dict[str, Any]) -> Buffered:
    """A buffered ``ca.conic`` that :meth:`Buffered.renew` builds anew (fresh solver state)."""
    def make() -> ca.Function:
        return ca.conic(name, plugin, sparsity, opts)

    return Buffered(make(), remake=make)


def renew_quietly(qp: Buffered) -> None:
    """Rebuild a QP solver after a failed solve, without its banner.

    A QP on NaN data (or a failed one) can leave qpOASES's hot-start state broken: later
    QPs then returned NaN multipliers with finite steps. A new qpOASES memory prints its
    licence banner, hence the silencing.
    """
    with quiet_c_stdout():
        qp.renew()


def reset_solver(solver: Any) -> None:
    """Forget what ``solver`` (a back-end of :func:`make_solver`) carries between calls.

    Renews the memory of every :class:`Buffered` function it holds, one level into the
    objects it delegates to (a cold-start IPOPT, a condensation); what a call computes from
    its arguments alone is unchanged. The controller calls this on ``reset()``.

    Parameters
    ----------
    solver : object
        A back-end of :func:`make_solver`.
    """
    seen: set[int] = set()

    def visit(obj: Any, depth: int) -> None:
        if id(obj) in seen or depth > 2:
            return
        seen.add(id(obj))
        if isinstance(obj, Buffered):
            obj.renew()
            return
        for value in getattr(obj, "__dict__", {}).values():
            if isinstance(value, Buffered) or type(value).__module__.startswith(_PACKAGE):
                visit(value, depth + 1)

    visit(solver, 0)


def vec(x: Any, n: int) -> NDArray:
    """``x`` as a float vector of length ``n``."""
    return np.asarray(x, float).reshape(n)
