"""The ``lbnmpc`` command line: design, verify, simulate, reproduce, campaign."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from .mpc.solvers import SOLVERS as SOLVER_CHOICES


def _cmd_design(args: argparse.Namespace) -> int:
    from . import plotting
    from .spec import design_from_spec, load_spec

    spec = load_spec(args.spec)
    d = design_from_spec(spec, progress=not args.quiet)
    out = d.save(args.output)
    report = Path(args.report) if args.report else out.with_suffix("").with_name(
        out.stem + "_report")
    report.mkdir(parents=True, exist_ok=True)
    (report / "design.md").write_text(d.summary() + "\n")
    dims = (2, 3) if d.plant.nx >= 4 else (0, 1)
    plotting.save(plotting.plot_tightened(d, dims=dims), report / "tightened_sets.png")
    names = d.plant.state_names
    plotting.save(plotting.plot_terminal_region(d, None, (0, 1),
                                                f"Ω in ({names[0]}, {names[1]})"),
                  report / f"terminal_{names[0]}_{names[1]}.png")
    print(d.summary())
    print(f"\nwrote {out} and {report}/")
    return 0


def _cmd_verify(args: argparse.Namespace) -> int:
    from .design import Design
    from .terminal import constraint_level, robust_terminal
    from .tubes import Box, sample_error_dynamics, sample_model_errors

    if args.samples < 1:
        raise ValueError(f"--samples must be >= 1, got {args.samples}: a check of 0 "
                         f"samples proves nothing")
    d = Design.load(args.design)
    n = args.samples
    results: list[tuple[str, bool, str]] = []

    def check(name: str, holds: bool, label: str, detail: str = "") -> None:
        results.append((name, holds, label))
        extra = f"; {detail}" if detail else ""
        print(f"{name}: {'pass' if holds else 'FAIL'} — {label}{extra}")

    inv = d.terminal.verify_invariance(d.plant, n_samples=n, seed=args.seed,
                                       U=d.U_tight[d.N])
    check("terminal invariance (nominal, under κ_f)", inv.passed,
          f"sampled ({inv.n_samples} points, {inv.n_starts} NLP starts)",
          f"worst V_f(x+)/α − 1 = {inv.worst_margin:.3g} (<= 0 holds)")
    region = d.W_region
    if region is not None and d.plant.ntheta:
        w = sample_model_errors(d.plant, region[0], region[1], d.plant.theta_box, d.plant.D,
                                n, args.seed + 1)
        check("W covers the model error", bool(np.all(d.W.contains(w, tol=1e-12))),
              f"sampled ({n} points)")
    else:
        print("W covers the model error: skipped (W was given explicitly, or the plant "
              "has no θ)")
    if d.gaps and region is not None:
        Xr = Box(np.maximum(region[0].lb, d.plant.X.interval_hull().lb),
                 np.minimum(region[0].ub, d.plant.X.interval_hull().ub))
        H = Box(np.min([Z.interval_hull().lb for Z in d.gaps], axis=0),
                np.max([Z.interval_hull().ub for Z in d.gaps], axis=0))
        e = sample_error_dynamics(d.plant, d.A + d.B @ d.K_tube, d.K_tube, Xr, region[1], H,
                                  n, args.seed + 2)
        Wt = d.W_total
        excess = float(max(np.max(np.maximum(e - Wt.ub, Wt.lb - e)), 0.0))
        what = "W ⊕ R" if d.remainder is not None else "W (remainder switched off)"
        check(f"error dynamics (model error + remainder) in {what}",
              excess <= 1e-12 * max(1.0, float(np.abs(Wt.ub).max())),
              f"sampled ({n} points, gaps at the vertices of their hull)",
              f"largest excess {excess:.3g}")
    try:
        alpha_i = constraint_level(d.P, d.K, X=d.X_tight[d.N], U=d.U_tight[d.N],
                                   x_e=d.plant.x_e, u_e=d.plant.u_e)[0]
        inside = d.alpha <= alpha_i * (1 + 1e-9)
    except ValueError:  # x_e on or outside a tightened facet: no ellipsoid fits
        inside = False
    check("terminal set inside the stage-N tightened sets (Ω ⊆ X ⊖ T_N, "
          "K_terminal Ω ⊆ U ⊖ K_tube T_N)", inside, "exact (closed form per facet)")
    if d.gaps and d.terminal.time == "discrete":
        rob = robust_terminal(d.plant, d.terminal, d.gaps[-1], d.X_tight[d.N - 1],
                              d.U_tight[d.N - 1], seed=args.seed)
        # Reported, not a failure of the file: the design records whether it held.
        print(f"robust terminal conditions of Lemma 1: {'pass' if rob.holds else 'no'} — "
              f"{rob.label}")
    empty = [k for k, S in enumerate(d.X_tight) if S.is_empty()]
    empty += [k for k, S in enumerate(d.U_tight) if S.is_empty()]
    check("tightened sets non-empty", not empty,
          "exact (per facet / LP)", "" if not empty else f"empty at stages {empty}")
    # T_{k+1} = T_k ⊕ E_k contains T_k exactly when 0 ∈ E_k (exact membership test).
    if d.gaps:
        nested = all(bool(Z.contains(np.zeros(d.plant.nx), tol=1e-12)) for Z in d.gaps)
        check("tube nested T_k ⊆ T_(k+1) (0 ∈ E_k)", nested, "exact")
    failures = [name for name, ok, _ in results if not ok]
    if failures:
        print("FAILED: " + ", ".join(failures))
        return 1
    print(f"all {len(results)} checks passed (labels say which are exact and which sampled)")
    return 0


#: Exit code of ``lbnmpc simulate`` when the true state or input left X or U.
EXIT_VIOLATED = 3

#: The exit codes of ``lbnmpc simulate``, shown by its ``--help``.
SIMULATE_EPILOG = (
    "exit codes: 0 ok; 1 internal error; 2 user error (bad arguments, spec or design "
    "file); 3 the true state or input violated X or U. Steps without the tube guarantee "
    "(no feasible plan of the tightened problem, or a state slack used) are counted in "
    "metrics.json "
    "(steps_without_guarantee) and announced by a one-line warning on stderr.")


def _guarantee_line(r, m: dict) -> str | None:
    """The one-line stderr warning of a run without the guarantee or with violations."""
    n_bad, sv, iv = m["steps_without_guarantee"], m["state_violations"], m["input_violations"]
    if not (n_bad or sv or iv):
        return None
    parts = []
    if n_bad:
        k0 = m["first_step_without_guarantee"]
        why = r.guarantee_reasons[k0] if k0 < len(r.guarantee_reasons) else ""
        parts.append(f"no tube guarantee on {n_bad} of {m['steps']} steps (first at k = {k0}"
                     + (f": {why})" if why else ")"))
    if sv or iv:
        parts.append(f"true state outside X at {sv} samples (smallest margin "
                     f"{m['min_state_margin']:.3g}), input outside U at {iv}; exit code "
                     f"{EXIT_VIOLATED}")
    else:
        parts.append("X and U were not violated")
    return "warning: " + "; ".join(parts)


def _cmd_simulate(args: argparse.Namespace) -> int:
    """Run one closed loop; exit 3 when the true state or input violated X or U.

    Writes ``metrics.json``, ``metrics.md`` and the plots to ``--out`` and prints the
    metrics table; a run with steps without the tube guarantee, or with violations,
    also gets one warning line on stderr (the controller's own
    :class:`~lbnmpc.mpc.GuaranteeLostWarning` is folded into it).
    """
    from . import plotting
    from .design import Design
    from .mpc import GuaranteeLostWarning
    from .spec import simulate_from_spec

    d = Design.load(args.design)
    plant = d.plant
    if (args.steps is not None and args.steps < 1) or args.noise < 0:
        print("error: --steps must be >= 1 and --noise >= 0", file=sys.stderr)
        return 2
    if args.scenario == "tracking" and plant.nx != 4:
        print("error: --scenario tracking is the manipulator's reference; use stabilize",
              file=sys.stderr)
        return 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuaranteeLostWarning)  # reported below, one line
        r = simulate_from_spec(d, args.scenario, variant=args.controller, noise=args.noise,
                               steps=args.steps, solver=args.solver, seed=args.seed,
                               progress=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    m = r.metrics()
    (out / "metrics.json").write_text(json.dumps(m, indent=2))
    table = plotting.markdown_table(("metric", "value"), m.items())
    (out / "metrics.md").write_text(table)
    # Titles name the scenario: a stabilization run is not "tracking".
    tracking = args.scenario == "tracking"
    what = "tracking the paper's reference" if tracking else "stabilization to x_e"
    head = f"{args.controller.upper()}, {what}"
    plotting.save(plotting.plot_tracking([r], f"{head}: states", plant=plant),
                  out / "states.png")
    plotting.save(plotting.plot_tracking(
        [r], f"{head}: {'tracking errors x − x_r' if tracking else 'deviation x − x_e'}",
        errors=True, plant=plant), out / "errors.png")
    plotting.save(plotting.plot_inputs([r], title=f"{head}: inputs", plant=plant),
                  out / "inputs.png")
    plotting.save(plotting.plot_cost([r], f"{head}: optimal cost", plant=plant),
                  out / "cost.png")
    if plant.ntheta:
        plotting.save(plotting.plot_estimates([r], title=f"{head}: parameter estimates",
                                              plant=plant), out / "estimates.png")
    print(table)
    line = _guarantee_line(r, m)
    if line is not None:
        sys.stdout.flush()
        print(line, file=sys.stderr)
    return EXIT_VIOLATED if (m["state_violations"] or m["input_violations"]) else 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import reproduce

    reproduce(args.out, args.spec, steps=args.steps, progress=True)
    print(f"figures and claims.md written to {args.out}/")
    return 0


def _cmd_campaign(args: argparse.Namespace) -> int:
    try:
        from .campaign import campaign
    except ImportError as exc:  # pragma: no cover
        print(f"error: campaigns are not available: {exc}", file=sys.stderr)
        return 2
    from .design import Design

    d = Design.load(args.design)
    res = campaign(d, args.runs, seed=args.seed, variant=args.controller,
                   n_jobs=args.jobs, backend="dask" if args.scheduler else "loky",
                   scheduler=args.scheduler, out_dir=args.out, n_steps=args.steps,
                   scenario=args.scenario, solver=args.solver,
                   x0_spread=args.x0_spread if len(args.x0_spread) > 1 else args.x0_spread[0])
    print(res.to_markdown())
    s = res.summary
    if s.get("runs_without_guarantee"):
        print(f"warning: {s['runs_without_guarantee']} of {s['n_runs']} runs had steps "
              f"without the tube guarantee ({s['steps_without_guarantee']} steps in all); "
              f"{s['runs_with_state_violation']} runs violated X, "
              f"{s['runs_with_input_violation']} U", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (also used to render ``--help``)."""
    p = argparse.ArgumentParser(
        prog="lbnmpc", description="Learning-based nonlinear MPC with convex tubes: offline "
        "design from a TOML spec, verification, closed-loop simulation, the paper's "
        "experiments.")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("design", help="run the offline stage of a spec into a design file")
    d.add_argument("spec", help="TOML spec (see examples/two_link.toml)")
    d.add_argument("-o", "--output", default="design.lbn", help="design file to write")
    d.add_argument("--report", default=None, help="report folder (default <output>_report)")
    d.add_argument("--quiet", action="store_true", help="no per-stage timing lines")
    d.set_defaults(func=_cmd_design)

    v = sub.add_parser("verify", help="re-check a saved design; exit code 1 on any failure")
    v.add_argument("design", help="design file (.lbn)")
    v.add_argument("--samples", type=int, default=20000,
                   help="samples per sampled check, >= 1 (default: %(default)s)")
    v.add_argument("--seed", type=int, default=0, help="random seed")
    v.set_defaults(func=_cmd_verify)

    s = sub.add_parser("simulate", help="closed loop of a design, with plots and metrics",
                       epilog=SIMULATE_EPILOG)
    s.add_argument("design", help="design file (.lbn)")
    s.add_argument("--scenario", choices=("tracking", "stabilize"), default="tracking",
                   help="the paper's moving reference, or stabilization to x_e")
    s.add_argument("--controller", choices=("lbnmpc", "nmpc", "ampc"), default="lbnmpc",
                   help="LBNMPC (cost on the learned, constraints on the nominal model), "
                   "NMPC (nominal only), AMPC (learned model for both)")
    s.add_argument("--solver", choices=SOLVER_CHOICES, default=None,
                   help="NLP solver (default: the spec's simulation.solver)")
    s.add_argument("--noise", type=float, default=0.0,
                   help="std of Gaussian noise on the measured velocities")
    s.add_argument("--steps", type=int, default=None, help="samples (default from the spec)")
    s.add_argument("--seed", type=int, default=0, help="noise seed")
    s.add_argument("--out", required=True, help="output folder")
    s.set_defaults(func=_cmd_simulate)

    r = sub.add_parser("reproduce", help="all experiments of the paper's Section 4")
    r.add_argument("--out", default="results", help="output folder")
    r.add_argument("--spec", default=None, help="spec (default: the built-in two_link.toml)")
    r.add_argument("--steps", type=int, default=None, help="samples per run (default spec)")
    r.set_defaults(func=_cmd_reproduce)

    c = sub.add_parser("campaign", help="Monte Carlo closed loops over θ, disturbances, x0")
    c.add_argument("design", help="design file (.lbn)")
    c.add_argument("--runs", type=int, default=100, help="number of closed loops")
    c.add_argument("--jobs", type=int, default=1, help="local worker processes")
    c.add_argument("--scheduler", default=None, help="Dask scheduler address (a cluster)")
    c.add_argument("--controller", choices=("lbnmpc", "nmpc", "ampc"), default="lbnmpc")
    c.add_argument("--steps", type=int, default=300, help="samples per run")
    c.add_argument("--scenario", choices=("tracking", "regulation"), default="tracking",
                   help="the paper's moving reference, or regulation to x_e")
    c.add_argument("--solver", choices=SOLVER_CHOICES, default="ipopt", help="NLP solver")
    c.add_argument("--x0-spread", type=float, nargs="+", default=[0.02],
                   help="half-widths of the box around x_r(0) the initial states are drawn "
                   "in (one value, or one per state)")
    c.add_argument("--seed", type=int, default=0, help="campaign seed")
    c.add_argument("--out", required=True, help="output folder (resumable)")
    c.set_defaults(func=_cmd_campaign)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lbnmpc`` command."""
    from .spec import SpecError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except SpecError as exc:
        print(f"error in spec: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError, TypeError, KeyError) as exc:
        print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
