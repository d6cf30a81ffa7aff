"""Benchmark: the tube sums C_k and the tightened state set X ⊖ C_N in R^4, lbnmpc.tubes
against zonoopt and the polytope libraries polytope, pytope and pycddlib.

Problem: the two-link manipulator's closed loop ``A_K = A + B K`` (``K = -dlqr(A, B, I,
10 I)``, python-control's gain negated for the convention ``u = K x``), the box
``W = ±(0.001, 0.001, 0.01, 0.08)`` (full-dimensional, so vertex/facet libraries can
handle it; ``--w-half`` changes it) and ``X = {|q| <= pi/2, |qdot| <= 1}``. For each N in
{5, 10, 20, 50, 100} every peer computes ``C_1, ..., C_N`` and ``X ⊖ C_N`` and returns
the tightened offsets (the h vector of ``X ⊖ C_N`` in X's rows ``[I; -I]``).

Each peer (and our own code) runs in its own subprocess, one per N, with a wall-time
limit (``--timeout``, default 60 s, including imports) and an address-space limit
(``--mem-gb``, default 4, RLIMIT_AS). A vertex/facet peer that fails at some N is not
tried at larger N. Reported per N: median time, ratio peer/ours, and the largest
error of the peer's offsets against ours (``+``: the peer tightens *less* than the exact
answer — unsound; ``-``: more — conservative). Ours is also checked against an
independent long-double sum of ``||H_i A_K^j G_W||_1``. ``mrpi_outer(A_K, W, 1e-5)`` is
timed for ours only.

Usage::

    python benchmarks/bench_tubes.py [--quick] [--out results/bench_tubes.json]
"""

from __future__ import annotations

import argparse
import cProfile
import datetime as _dt
import io
import json
import os
import platform
import pstats
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from lbnmpc._json import to_jsonable

HERE = os.path.dirname(os.path.abspath(__file__))
WORKER = os.path.join(HERE, "tube_peers", "worker.py")
N_FULL = (5, 10, 20, 50, 100)
N_QUICK = (5, 10)
W_HALF_DEFAULT = (0.001, 0.001, 0.01, 0.08)
EXACT_TOL = 1e-12  # the target for our offsets
SOUND_TOL = 1e-9  # a peer's offset above ours by more than this is flagged unsound
FAST_S = 0.05  # runs with a median below this get --rounds interleaved repetitions

# (peer, variant, label, stop at first failure)
RUNS = [
    ("ours", "tube", "ours: reachable_tube + X - C_N", False),
    ("ours", "ops", "ours: loop of A_K @ S, C + S; X - C_N", False),
    ("ours", "tighten", "ours: reachable_tube + tighten (all k)", False),
    ("zonoopt", "pontry", "zonoopt: pontry_diff(exact=False)", True),
    ("zonoopt", "support", "zonoopt: h - C_N.support(H)", True),
    ("zonoopt", "exact", "zonoopt: pontry_diff(exact=True)", True),
    ("polytope", "vertex", "polytope: vertex sums + qhull", True),
    ("pytope", "shipped", "pytope: C + S, X - C (as shipped)", True),
    ("pytope", "highs", "pytope: same, solve_lp -> HiGHS", True),
    ("pycddlib", "vhv", "pycddlib: vertex sums, V->H->V", True),
    ("pycddlib", "redund", "pycddlib: vertex sums, redundancy removal", True),
    ("pycddlib", "vhv-gmp", "pycddlib: V->H->V in exact rationals (gmp)", True),
]
BASELINE = ("ours", "tube")
INSTALL_HINTS = {
    "pycddlib": "optional extra 'cdd': pycddlib 3 builds from source and needs cddlib and "
                "GMP headers (Debian: apt-get install libcdd-dev libgmp-dev, then "
                "pip install -e '.[cdd]')",
    "pytope": "optional extra 'cdd': pytope 0.0.4 (2020) requires pycddlib, which needs "
              "libcdd-dev and libgmp-dev (then pip install -e '.[cdd]')",
}


# ----------------------------------------------------------------------------- problem
def build_problem(w_half=W_HALF_DEFAULT) -> dict:
    import control

    from lbnmpc.plants import two_link_manipulator

    p = two_link_manipulator()
    A, B = p.jacobians()
    A, B = np.asarray(A, float), np.asarray(B, float)
    K_lqr, _, _ = control.dlqr(A, B, np.eye(A.shape[0]), 10 * np.eye(B.shape[1]))
    K = -np.asarray(K_lqr, float)
    A_K = A + B @ K
    n = A.shape[0]
    w_half = np.asarray(w_half, float)
    X_lb, X_ub = np.asarray(p.X.lb, float), np.asarray(p.X.ub, float)
    H = np.vstack([np.eye(n), -np.eye(n)])
    h = np.concatenate([X_ub, -X_lb])
    return {"A_K": A_K, "K": K, "A": A, "B": B, "G_W": np.diag(w_half), "W_half": w_half,
            "H": H, "h": h, "X_lb": X_lb, "X_ub": X_ub,
            "U_lb": np.asarray(p.U.lb, float), "U_ub": np.asarray(p.U.ub, float),
            "Ts": float(p.Ts) if hasattr(p, "Ts") else None,
            "eig_abs_A_K": np.sort(np.abs(np.linalg.eigvals(A_K)))[::-1]}


def reference_offsets(prob: dict, N: int) -> np.ndarray:
    """``h - Σ_{j<N} ||H_i A_K^j G_W||_1`` in long double, one product per step
    (independent of lbnmpc: a check of our own offsets)."""
    A = prob["A_K"].astype(np.longdouble)
    M = prob["G_W"].astype(np.longdouble)
    H = prob["H"].astype(np.longdouble)
    s = np.zeros(H.shape[0], dtype=np.longdouble)
    for _ in range(N):
        s += np.abs(H @ M).sum(axis=1)
        M = A @ M
    return (prob["h"].astype(np.longdouble) - s).astype(float)


# ----------------------------------------------------------------------------- workers
def _limits(mem_bytes: int):
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))
    return apply


def _parse(stdout: str) -> tuple[dict | None, dict | None]:
    result = last_progress = None
    for line in (stdout or "").splitlines():
        if line.startswith("RESULT "):
            result = json.loads(line[7:])
        elif line.startswith("PROGRESS "):
            last_progress = json.loads(line[9:])
    return result, last_progress


def call_worker(args: list[str], timeout: float, mem_gb: float) -> dict:
    cmd = [sys.executable, WORKER, *args, "--budget", str(timeout)]
    env = dict(os.environ)
    env["PYTHONWARNINGS"] = "ignore"
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env,
                           preexec_fn=_limits(int(mem_gb * 2**30)))
    except subprocess.TimeoutExpired as e:
        out = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        res, prog = _parse(out)
        if res is not None and res.get("status") == "ok":  # killed during a repeat
            res["note"] = f"timeout (> {timeout:g} s) in a repeat after {res['time']['runs']} runs"
            res["progress"] = prog
            res["wall"] = time.perf_counter() - t0
            return res
        return {"status": "timeout", "error": f"timeout (> {timeout:g} s wall, incl. import)",
                "progress": prog, "wall": time.perf_counter() - t0}
    res, prog = _parse(r.stdout)
    wall = time.perf_counter() - t0
    if res is None:
        err = (r.stderr or "").strip().splitlines()
        tail = err[-1] if err else ""
        mem_words = ("bad_alloc", "MemoryError", "Cannot allocate", "out of memory")
        if any(w in (r.stderr or "") for w in mem_words):
            status, msg = "memory", f"memory limit ({mem_gb:g} GB address space): {tail}"
        elif r.returncode < 0:
            status, msg = "crash", f"killed by signal {-r.returncode}: {tail}"
        else:
            status, msg = "crash", f"exit {r.returncode}: {tail}"
        return {"status": status, "error": msg[:400], "progress": prog, "wall": wall}
    if res.get("status") == "memory":
        res["error"] = f"memory limit ({mem_gb:g} GB address space): {res.get('error')}"
    res["progress"] = prog
    res["wall"] = wall
    return res


def probe_peers(timeout: float, mem_gb: float) -> dict:
    out = {}
    for peer in dict.fromkeys(p for p, *_ in RUNS):
        r = call_worker(["--peer", peer, "--probe"], timeout, mem_gb)
        if r.get("status") == "ok":
            out[peer] = {"status": "ok", "version": r["version"], "variants": r["variants"]}
        else:
            out[peer] = {"status": "not installable",
                         "error": r.get("error", "?"), "hint": INSTALL_HINTS.get(peer, "")}
            print(f"# skipping {peer}: not installed ({INSTALL_HINTS.get(peer) or r.get('error')})",
                  file=sys.stderr)
    return out


# ----------------------------------------------------------------------------- analysis
def classify(offsets, exact) -> dict:
    """Worst error over every answer the peer gave (``offsets`` may hold several rows)."""
    off = np.atleast_2d(np.asarray(offsets, float))
    if off.shape[1:] != exact.shape or not np.all(np.isfinite(off)):
        return {"max_abs_err": None, "max_signed": None, "min_signed": None,
                "verdict": "no offsets (rows missing or not finite)"}
    d = off - exact
    worst = float(np.max(np.abs(d)))
    hi, lo = float(np.max(d)), float(np.min(d))
    if hi > SOUND_TOL:
        verdict = f"UNSOUND: tightens less by up to {hi:.3g}"
    elif lo < -SOUND_TOL:
        verdict = f"conservative by up to {-lo:.3g}"
    elif worst <= EXACT_TOL:
        verdict = "exact (<= 1e-12)"
    else:
        verdict = f"exact to {worst:.1e}"
    return {"max_abs_err": worst, "max_signed": hi, "min_signed": lo, "verdict": verdict}


def _fmt_ms(t: float | None) -> str:
    if t is None:
        return "–"
    ms = 1e3 * t
    return f"{ms:.3g}" if ms < 1000 else f"{ms:,.0f}"


def _fail_text(r: dict) -> str:
    s = r.get("status")
    prog = r.get("progress") or {}
    where = ""
    if prog.get("k") is not None:
        where = f"; last done k={prog['k']}"
        if prog.get("vertices") is not None:
            where += f" ({prog['vertices']} vertices)"
    elif prog.get("stage"):
        where = f"; {prog['stage']}"
        if prog.get("result_nG") is not None:
            where += f" (result nG={prog['result_nG']}, nC={prog.get('result_nC')})"
    if s == "timeout":
        return f"timeout{where}"
    if s == "memory":
        return f"memory limit{where}"
    if s == "skipped":
        return r.get("error", "skipped")
    return f"{s}: {r.get('error', '')[:120]}{where}"


def markdown(results: dict) -> str:
    Ns = results["N"]
    runs = results["runs"]
    peers = results["peers"]
    lines = []
    lines.append("### Peers\n")
    lines.append("| peer | status | version / reason |")
    lines.append("|---|---|---|")
    for name, p in peers.items():
        if p["status"] == "ok":
            lines.append(f"| {name} | installed | {p['version']} |")
        else:
            lines.append(f"| {name} | not installable | {p['error']}; {p.get('hint', '')} |")
    lines.append("")

    def cell(label, N):
        return runs.get(label, {}).get(str(N))

    base_label = next(lbl for p, v, lbl, _ in RUNS if (p, v) == BASELINE)
    head = "| method | " + " | ".join(f"N={N}" for N in Ns) + " |"
    sep = "|---|" + "---|" * len(Ns)
    lines.append("### Time, median [ms] (ratio to ours = reachable_tube + X - C_N)\n")
    lines.append(head)
    lines.append(sep)
    for _, _, label, _ in RUNS:
        if label not in runs:
            continue
        row = []
        for N in Ns:
            r, b = cell(label, N), cell(base_label, N)
            if r is None:
                row.append("–")
            elif r["status"] != "ok":
                row.append(_fail_text(r))
            else:
                t = r["time"]["median"]
                ratio = ""
                if b and b.get("status") == "ok" and label != base_label:
                    ratio = f" ({t / b['time']['median']:.3g}x)"
                note = " (then killed/failed in a repeat)" if r.get("note") else ""
                row.append(f"{_fmt_ms(t)}{ratio} [{r['time']['runs']} runs]{note}")
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    lines.append("")
    lines.append("### Time without building the library's sets from the arrays (`setup`), "
                 "median [ms] (ratio to ours)\n")
    lines.append(head)
    lines.append(sep)
    for _, _, label, _ in RUNS:
        if label not in runs:
            continue
        row = []
        for N in Ns:
            r, b = cell(label, N), cell(base_label, N)
            if r is None or r["status"] != "ok":
                row.append("–")
                continue
            t = r["time"]["core_median"]
            ratio = ""
            if b and b.get("status") == "ok" and label != base_label:
                ratio = f" ({t / b['time']['core_median']:.3g}x)"
            row.append(f"{_fmt_ms(t)}{ratio}")
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    lines.append("")
    lines.append("### Largest error of the tightened offsets (h of X ⊖ C_N) vs ours\n")
    lines.append("`+` = tightens less than exact (UNSOUND), `-` = more (conservative).\n")
    lines.append(head)
    lines.append(sep)
    ref_row = []
    for N in Ns:
        b = cell(base_label, N)
        ref_row.append(f"{b['ref_err']:.1e}" if b and b.get("ref_err") is not None else "–")
    lines.append("| ours vs long-double reference | " + " | ".join(ref_row) + " |")
    for _, _, label, _ in RUNS:
        if label not in runs:
            continue
        row = []
        for N in Ns:
            r = cell(label, N)
            if r is None or r["status"] != "ok" or r.get("max_abs_err") is None:
                row.append("–" if r is None or r["status"] != "ok"
                           else r.get("verdict", "–"))
                continue
            sgn = "+" if r["max_signed"] > -r["min_signed"] else "-"
            if r["max_abs_err"] == 0:
                sgn = ""
            row.append(f"{sgn}{r['max_abs_err']:.2g} ({r['verdict']})")
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    lines.append("")
    lines.append("### Set sizes (C_N)\n")
    lines.append(head)
    lines.append(sep)
    for _, _, label, _ in RUNS:
        if label not in runs:
            continue
        row = []
        for N in Ns:
            r = cell(label, N)
            info = (r or {}).get("info") or {}
            parts = []
            for key, short in (("generators_C_N", "gens"), ("vertices_C_N", "verts"),
                               ("facets_C_N", "facets"), ("result_nG", "diff nG"),
                               ("result_nC", "diff nC")):
                if info.get(key) is not None:
                    parts.append(f"{short} {info[key]}")
            row.append(", ".join(parts) if parts else "–")
        lines.append(f"| {label} | " + " | ".join(row) + " |")
    lines.append("")
    m = results.get("mrpi")
    if m:
        lines.append("### mrpi_outer(A_K, W, eps) (ours)\n")
        lines.append("| eps | time median [ms] | target | s (terms) | k | error bound | "
                     "generators | reduced | certified RPI |")
        lines.append("|---|---|---|---|---|---|---|---|---|")
        if m.get("status") == "ok":
            i = m["info"]
            ok = "met" if m["time"]["median"] < 0.1 else "MISSED"
            rounds = ", ".join(_fmt_ms(t) for t in m.get("round_medians", []))
            lines.append(f"| {i['eps']:g} | {_fmt_ms(m['time']['median'])} (rounds: {rounds}) | "
                         f"< 100 ms: {ok} | "
                         f"{i['s']} | {i['k']} | {i['error_bound']:.3g} | {i['generators']} | "
                         f"{i['reduced_generators']} | {i['certified_rpi']} |")
        else:
            lines.append(f"| {m.get('eps')} | {_fail_text(m)} | | | | | | | |")
        lines.append("")
    tg = results.get("targets")
    if tg:
        lines.append("### Targets\n")
        for t in tg:
            lines.append(f"* {t}")
        lines.append("")
    return "\n".join(lines)


def targets(results: dict) -> list[str]:
    runs = results["runs"]
    Ns = results["N"]
    label = {(p, v): lbl for p, v, lbl, _ in RUNS}
    base = runs.get(label[BASELINE], {})
    out = []
    errs = [base[str(N)].get("ref_err") for N in Ns if base.get(str(N), {}).get("status") == "ok"]
    if errs:
        worst = max(errs)
        out.append(f"exact offsets (<= 1e-12 vs the long-double reference): "
                   f"{'met' if worst <= EXACT_TOL else 'MISSED'} (worst {worst:.1e})")
    zo_labels = [label[("zonoopt", v)] for v in ("pontry", "support")]
    parts, ok_all = [], True
    for N in Ns:
        b = base.get(str(N))
        zs = [runs.get(lb, {}).get(str(N)) for lb in zo_labels]
        zs = [z for z in zs if z and z.get("status") == "ok"
              and (z.get("max_abs_err") or 0) <= 1e-9]
        if not b or b.get("status") != "ok" or not zs:
            parts.append(f"N={N}: n/a")
            continue
        best = min(z["time"]["median"] for z in zs)
        sp = best / b["time"]["median"]
        core = min(z["time"]["core_median"] for z in zs) / b["time"]["core_median"]
        ok_all &= sp >= 5
        parts.append(f"N={N}: {sp:.2g}x (without setup {core:.2g}x)")
    out.append("ours >= 5x faster than the fastest exact zonoopt variant at every N: "
               f"{'met' if ok_all else 'MISSED'} (" + ", ".join(parts) + ")")
    m = results.get("mrpi")
    if m and m.get("status") == "ok":
        out.append(f"mrpi_outer(eps={m['info']['eps']:g}) < 0.1 s: "
                   f"{'met' if m['time']['median'] < 0.1 else 'MISSED'} "
                   f"({_fmt_ms(m['time']['median'])} ms, s={m['info']['s']} terms)")
    return out


def summary_rows(results: dict) -> list[dict]:
    """The speed-table rows (see benchmarks/summary.py), from the same data as targets()."""
    import summary

    runs, Ns = results["runs"], results["N"]
    label = {(p, v): lbl for p, v, lbl, _ in RUNS}
    base = runs.get(label[BASELINE], {})
    ok = [N for N in Ns if base.get(str(N), {}).get("status") == "ok"]
    rows = []
    if ok:
        t = [base[str(N)]["time"]["median"] for N in ok]
        errs = [base[str(N)].get("ref_err") or 0.0 for N in ok]
        zo = [label[("zonoopt", v)] for v in ("pontry", "support")]
        sps = []
        for N in ok:
            zs = [runs.get(lb, {}).get(str(N)) for lb in zo]
            zs = [z for z in zs if z and z.get("status") == "ok"
                  and (z.get("max_abs_err") or 0) <= 1e-9]
            if zs:
                sps.append(min(z["time"]["median"] for z in zs) / base[str(N)]["time"]["median"])
        vs = (f", {min(sps):.2g}–{max(sps):.2g}× faster than zonoopt (same run)"
              if sps else ", zonoopt not measured")
        rows.append(summary.row(
            f"C_k and X ⊖ C_N in R⁴, N = {min(ok)} … {max(ok)}, through the public classes",
            f"{_fmt_ms(min(t))}–{_fmt_ms(max(t))} ms{vs}; offsets exact to {max(errs):.1e}",
            "≥ 5× zonoopt at every N", bool(sps) and len(sps) == len(ok) and min(sps) >= 5))
    m = results.get("mrpi")
    if m and m.get("status") == "ok":
        rows.append(summary.row(
            f"mRPI outer bound (ε = {m['info']['eps']:g}), gentle tube gain "
            f"(s = {m['info']['s']})", f"{_fmt_ms(m['time']['median'])} ms median",
            "< 0.1 s", m["time"]["median"] < 0.1))
    return rows


def profile_ours(prob: dict, N: int, reps: int = 2000) -> str:
    """cProfile of our pipeline (variant "tube") in this process; the top entries."""
    sys.path.insert(0, HERE)
    from tube_peers import peer_ours

    peer_ours.run(prob, N, "tube")
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(reps):
        peer_ours.run(prob, N, "tube")
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(18)
    return f"cProfile, {reps} runs of ours (tube) at N={N}, sorted by own time:\n" + s.getvalue()


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N in {5, 10} only")
    ap.add_argument("--N", type=int, nargs="+", default=None, help="override the N values")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(HERE), "results",
                                                  "bench_tubes.json"))
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per peer and N")
    ap.add_argument("--mem-gb", type=float, default=4.0, help="address-space limit per peer")
    ap.add_argument("--peers", nargs="+", default=None,
                    help="subset of peers (ours always runs): zonoopt polytope pytope pycddlib")
    ap.add_argument("--w-half", type=float, nargs=4, default=W_HALF_DEFAULT,
                    help="half-widths of the box W")
    ap.add_argument("--mrpi-eps", type=float, default=1e-5)
    ap.add_argument("--rounds", type=int, default=3,
                    help="interleaved repetitions (fresh subprocesses) of the fast runs; the "
                         "round with the lowest median is kept (the machine is shared)")
    ap.add_argument("--profile", action="store_true",
                    help="also cProfile ours at the largest N and print the top entries")
    a = ap.parse_args(argv)
    Ns = tuple(a.N) if a.N else (N_QUICK if a.quick else N_FULL)
    Ns = tuple(sorted(set(Ns)))
    prob = build_problem(a.w_half)
    runs_cfg = [r for r in RUNS if r[0] == "ours" or a.peers is None or r[0] in a.peers]

    tmpdir = tempfile.mkdtemp(prefix="bench_tubes_")
    prob_path = os.path.join(tmpdir, "problem.json")
    with open(prob_path, "w") as f:
        json.dump(to_jsonable(prob), f)

    print(f"# bench_tubes  N={list(Ns)}  timeout {a.timeout:g} s  memory {a.mem_gb:g} GB",
          file=sys.stderr)
    peers = probe_peers(a.timeout, a.mem_gb)
    results = {"N": list(Ns), "peers": peers, "runs": {}, "problem": to_jsonable(prob),
               "meta": {"date_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                        "python": sys.version.split()[0], "numpy": np.__version__,
                        "platform": platform.platform(), "cpus": os.cpu_count(),
                        "timeout_s": a.timeout, "mem_gb": a.mem_gb,
                        "w_half": list(a.w_half), "quick": a.quick,
                        "sound_tol": SOUND_TOL, "exact_tol": EXACT_TOL,
                        "rounds": a.rounds, "loadavg_start": os.getloadavg()}}
    base_label = next(lbl for p, v, lbl, _ in RUNS if (p, v) == BASELINE)
    failed_at: dict[str, int] = {}
    for N in Ns:
        exact = None
        ref_N = reference_offsets(prob, N)
        for rnd in range(a.rounds):
            for peer, variant, label, stop in runs_cfg:
                per_N = results["runs"].setdefault(label, {})
                prev = per_N.get(str(N))
                if peers.get(peer, {}).get("status") != "ok":
                    per_N[str(N)] = {"status": "not installable",
                                     "error": peers.get(peer, {}).get("error", "?")}
                    continue
                if label in failed_at:
                    if failed_at[label] == N:
                        continue
                    per_N[str(N)] = {"status": "skipped",
                                     "error": f"skipped (failed at N={failed_at[label]})"}
                    continue
                if rnd > 0 and (prev is None or prev.get("status") != "ok"
                                or prev["time"]["median"] > FAST_S):
                    continue  # only fast, successful runs get more rounds
                print(f"  {label:48s} N={N:<4d} round {rnd + 1}", end=" ", file=sys.stderr,
                      flush=True)
                load = os.getloadavg()[0]
                r = call_worker(["--peer", peer, "--variant", variant, "--problem",
                                 prob_path, "--N", str(N)], a.timeout, a.mem_gb)
                r.update(peer=peer, variant=variant, N=N, loadavg_1min_before=load)
                if r.get("status") != "ok":
                    print(_fail_text(r), file=sys.stderr)
                    if stop:
                        failed_at[label] = N
                    per_N[str(N)] = r
                    continue
                off = np.asarray(r["offsets"], float)
                if label == base_label:
                    r["ref_err"] = float(np.max(np.abs(off - ref_N)))
                    if exact is None:
                        exact = off
                r.update(classify(r.get("offsets_all", off),
                                  ref_N if exact is None else exact))
                if len(r.get("offsets_all", [])) > 1:
                    r["verdict"] += f" ({len(r['offsets_all'])} different answers)"
                print(f"{1e3 * r['time']['median']:10.3f} ms  {r['verdict']}",
                      file=sys.stderr)
                medians = (prev or {}).get("round_medians", []) + [r["time"]["median"]]
                r["round_medians"] = medians
                if prev is not None and prev.get("status") == "ok" \
                        and prev["time"]["median"] <= r["time"]["median"]:
                    prev["round_medians"] = medians  # keep the least disturbed round
                else:
                    per_N[str(N)] = r

    m, medians = None, []
    for _ in range(max(1, a.rounds)):  # fresh subprocesses; keep the least disturbed round
        r = call_worker(["--peer", "ours", "--problem", prob_path, "--mrpi-eps",
                         repr(a.mrpi_eps)], a.timeout, a.mem_gb)
        if r.get("status") == "ok":
            medians.append(r["time"]["median"])
            if m is None or m.get("status") != "ok" or r["time"]["median"] < m["time"]["median"]:
                m = r
        elif m is None:
            m = r
    m["eps"] = a.mrpi_eps
    m["round_medians"] = medians
    results["mrpi"] = m
    results["targets"] = targets(results)
    md = markdown(results)
    results["markdown"] = md
    if a.profile:
        results["profile"] = profile_ours(prob, max(Ns))
    import summary

    summary.write(a.out, "bench_tubes", summary_rows(results), to_jsonable(results),
                  sys.argv[1:] if argv is None else argv)
    print(md)
    if a.profile:
        print("```\n" + results["profile"] + "```")
    print(f"(JSON written to {a.out})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
