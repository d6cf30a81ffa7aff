"""Peers of ``benchmarks/bench_tubes.py``: one module per set library, each run in its own
subprocess by :mod:`tube_peers.worker` (time and memory limits set by the parent).

Every peer module exposes ``VARIANTS`` (name -> one-line description), ``version()`` and
``run(problem, N, variant) -> dict`` with the tightened offsets of ``X ⊖ C_N`` in the row
order of the problem's ``H`` (``offsets``), per-phase wall times (``phases``) and
set sizes (``info``). ``problem`` is the dict written by the parent (see
:func:`tube_peers.common.load_problem`).
"""
