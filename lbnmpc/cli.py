"""The ``lbnmpc`` command line: design, verify, simulate, reproduce, campaign.

One error path for every subcommand (:func:`main`): a user error — a bad option, spec,
design file or output path — is one line ``error: <what and where>`` on stderr and exit
code 2; anything else is an internal error and keeps its traceback (exit code 1). Output
paths are checked before the long work starts and every file is written atomically
(:mod:`lbnmpc._atomic`). The exit codes are listed in :data:`EXIT_CODES_EPILOG`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
import textwrap
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from . import cli_knobs
from ._atomic import (
    atomic_dir,
    atomic_path,
    check_output_dir,
    check_output_file,
)
from ._atomic import write_text as _write_text
from ._cli_io import (
    SIGNALS,
    UsageError,
    capped_jobs,
    cli_words,
    factory_note,
    guarantee_line,
    on_signal,
    one_line_warnings,
    progress_for_logs,
    raise_interrupt,
    terminated,
    user_error,
)
from ._cli_io import PlainProgress as _PlainProgress  # noqa: F401 - tested by this name
from ._version import __version__
from .mpc.solvers import SOLVERS as SOLVER_CHOICES

#: Exit code of a user error (bad option, spec, design file or output path).
EXIT_USAGE = 2
#: Exit code of ``lbnmpc simulate`` when the true state or input left X or U.
EXIT_VIOLATED = 3
#: Exit code of ``lbnmpc design`` when the design failed its own checks (nothing written).
EXIT_CHECKS_FAILED = 4
#: Exit code after Ctrl-C (128 + SIGINT, the shell's convention).
EXIT_INTERRUPTED = 130
#: Exit code after SIGTERM (128 + SIGTERM), which stops a command as Ctrl-C does.
EXIT_TERMINATED = 143
#: Exit code when stdout was closed early (``lbnmpc verify d.lbn | head``): 128 + SIGPIPE.
EXIT_BROKEN_PIPE = 141

#: Checks of ``Design.diagnostics["checks"]`` that report a property instead of
#: certifying the file: ``robust_terminal`` (Lemma 1's robust terminal conditions) fails
#: on the paper's manipulator by construction (see the README); it is printed, never a
#: failure of ``lbnmpc design``.
REPORTED_PROPERTIES = frozenset({"robust_terminal"})

#: The scenario names: ``stabilize`` is documented; ``regulation`` (the campaign's old
#: name) is accepted by ``simulate`` and ``campaign`` for one release.
SCENARIO_ALIASES = {"regulation": "stabilize"}

#: Set this environment variable to 1 to get the traceback of user errors as well.
TRACEBACK_ENV = "LBNMPC_TRACEBACK"

EXIT_CODES_EPILOG = f"""\
exit codes (every subcommand):
  0    success
  1    internal error (a bug: the traceback is printed); `verify`: a check failed;
       `knobs`: no change tried makes Lemma 1's terminal step hold
  2    user error: bad option, spec, design file or output path -- one line
       "error: <what and where>" on stderr, nothing written
  3    `simulate`: the true state or input violated X or U
  4    `design`: the design failed its own checks; nothing written
       (--allow-failed-checks writes it and exits 0)
  130  interrupted (Ctrl-C); `campaign`: the finished runs are saved, rerun the same
       command to resume
  143  terminated (SIGTERM, e.g. `kill` or a batch scheduler): handled as Ctrl-C
  141  stdout was closed early (e.g. `lbnmpc verify design.lbn | head`)

Output paths are checked before any long computation; files are written atomically
(a temporary file in the same folder, then renamed), so no half-written file is left.
Progress is redrawn in place only on a terminal; a log gets one plain line per stage.
{TRACEBACK_ENV}=1 prints the traceback of user errors too."""

#: The exit codes of ``lbnmpc simulate``, shown by its ``--help``.
SIMULATE_EPILOG = (
    "exit codes: 0 ok; 1 internal error; 2 user error (bad arguments, spec or design "
    "file); 3 the true state or input violated X or U. Steps without the tube guarantee "
    "(no feasible plan of the tightened problem, or a state slack used) are counted in "
    "metrics.json "
    "(steps_without_guarantee) and announced by a one-line warning on stderr.")


#: Help of ``--trust`` (verify, simulate, campaign).
TRUST_HELP = ("deprecated, no effect: a design file of format 1-3 (its plant stored as "
              "CasADi serialized functions, which can run code when loaded) is refused "
              "either way; re-create it from its spec with 'lbnmpc design'")


# --------------------------------------------------------------------------- parsing and output
class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the epilog's layout and appends ``(default: ...)`` to every option with
    a meaningful default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("%(default)" in text or "(default:" in text or not action.option_strings
                or default is None
                or default is False or default is argparse.SUPPRESS):
            return text
        shown = " ".join(map(str, default)) if isinstance(default, list | tuple) \
            else str(default)
        return f"{text} (default: {shown.replace('%', '%%')})"


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and which reads ``-1e-3`` as a number.

    argparse takes ``-1e-3`` for an option (``expected one argument``); here any
    negative number, in any notation, is a value, so the option's own check can say
    what is wrong with it.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(
            r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)

    def error(self, message: str):  # noqa: D401 - argparse's hook
        """One line ``error: <prog>: <message>`` on stderr, exit code 2."""
        sys.stderr.write(f"error: {self.prog}: {message} (see {self.prog} --help)\n")
        sys.exit(EXIT_USAGE)


def _para(text: str) -> str:
    """A help paragraph wrapped for the raw-layout formatter."""
    return textwrap.fill(text, 79, break_on_hyphens=False)


def _int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got "
                                             f"{text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


def _jobs(text: str) -> int:
    """An argparse type: worker processes, >= 1 or -1 (one per CPU)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1 or -1, got "
                                         f"{text!r}") from None
    if value < 1 and value != -1:
        raise argparse.ArgumentTypeError(f"must be >= 1, or -1 for one per CPU; got {value}")
    return value


def _nonneg_float(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be finite and >= 0, got {text}")
    return value


_POSITIVE = _int_at_least(1)
_NONNEG = _int_at_least(0)


def _scenario(name: str) -> str:
    """The documented scenario name of ``name`` (a note on stderr for an alias)."""
    if name in SCENARIO_ALIASES:
        new = SCENARIO_ALIASES[name]
        print(f"note: --scenario {name} is deprecated and will be removed; it is the same "
              f"as --scenario {new}", file=sys.stderr)
        return new
    return name


def _save_figure(fig, path: Path) -> Path:
    """:func:`lbnmpc.plotting.save`, atomically (temporary name, then renamed)."""
    from . import plotting

    with atomic_path(path) as tmp:
        plotting.save(fig, tmp)
    return path


# --------------------------------------------------------------------------- design
def _failed_checks(d) -> list[str]:
    """The design's own checks that failed, as ``name (label, margin m)``; the reported
    properties (:data:`REPORTED_PROPERTIES`, and anything named a report) excluded."""
    failed = []
    for name, val in d.diagnostics.get("checks", {}).items():
        if name in REPORTED_PROPERTIES or "report" in name:
            continue
        holds = val.get("holds") if isinstance(val, dict) else val
        if holds is not None and not holds:
            if isinstance(val, dict):
                value = val.get("margin", val.get("value"))
                vtxt = "" if value is None else f", margin {value:.4g} (>= 0 holds)"
                failed.append(f"{name} ({val.get('label', '?')}{vtxt})")
            else:
                failed.append(name)
    return failed


def _cmd_design(args: argparse.Namespace) -> int:
    from . import plotting
    from .spec import design_from_spec, load_spec

    factory_note(args.spec)
    spec = load_spec(args.spec)
    out = check_output_file(args.output, "-o/--output")
    report = Path(args.report) if args.report else out.with_name(out.stem + "_report")
    check_output_dir(report, "--report")
    d = design_from_spec(spec, progress=not args.quiet)
    failed = _failed_checks(d)
    print(d.summary())
    if d.feasibility is not None:
        print("\n" + d.feasibility.to_text())
    if failed and not args.allow_failed_checks:
        sys.stdout.flush()
        print(f"error: the design failed {len(failed)} of its checks: {'; '.join(failed)}; "
              f"nothing written (--allow-failed-checks writes it anyway)", file=sys.stderr)
        return EXIT_CHECKS_FAILED
    # Report and design go to temporary names next to their targets and are moved
    # there at the end, the report first: a Ctrl-C leaves both as they were (never a
    # new report beside an old design file), and a design file exists only with its
    # report.
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp_out, atomic_dir(report) as tmp_report:
        feas = "" if d.feasibility is None else f"\n```text\n{d.feasibility.to_text()}\n```\n"
        _write_text(tmp_report / "design.md", d.summary() + "\n" + feas)
        dims = (2, 3) if d.plant.nx >= 4 else (0, 1)
        _save_figure(plotting.plot_tightened(d, dims=dims), tmp_report / "tightened_sets.png")
        names = d.plant.state_names
        _save_figure(plotting.plot_terminal_region(d, None, (0, 1),
                                                   f"Ω in ({names[0]}, {names[1]})"),
                     tmp_report / f"terminal_{names[0]}_{names[1]}.png")
        d.save(tmp_out)
    print(f"\nwrote {out} and {report}/")
    if failed:
        sys.stdout.flush()
        print(f"warning: written although {len(failed)} checks failed "
              f"(--allow-failed-checks): {'; '.join(failed)}", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------- verify
def _cmd_verify(args: argparse.Namespace) -> int:
    """Recompute the design's derived data and re-test its premises (:mod:`lbnmpc.verify`);
    one line per check, the last line counts what holds. Exit 1 when an integrity or a
    premise check fails; the robust terminal conditions are a property of the design,
    counted and printed, not a failure of the file."""
    from .design import Design
    from .verify import verify_design

    # check=False: the recomputation is the first block of checks below, printed item
    # by item instead of refusing the file at its first difference.
    d = Design.load(args.design, trusted=args.trust, check=False)
    report = verify_design(d, samples=args.samples, seed=args.seed)
    for c in report.checks:
        print(c.line())
    print(report.last_line())
    return 0 if report.file_holds else 1


# --------------------------------------------------------------------------- simulate
def _cmd_simulate(args: argparse.Namespace) -> int:
    """Run one closed loop; exit 3 when the true state or input violated X or U.

    Writes ``metrics.json``, ``metrics.md`` and the plots to ``--out`` and prints the
    metrics table and where it wrote them; a run with steps without the tube
    guarantee, or with violations, also gets one warning line on stderr (the
    controller's own :class:`~lbnmpc.mpc.GuaranteeLostWarning` is folded into it).
    """
    from . import plotting
    from .design import Design
    from .mpc import GuaranteeLostWarning
    from .reference import paper_reference_problem
    from .spec import simulate_from_spec

    scenario = _scenario(args.scenario)
    d = Design.load(args.design, trusted=args.trust)
    plant = d.plant
    problem = paper_reference_problem(plant) if scenario == "tracking" else None
    if problem is not None:
        raise UsageError(f"--scenario tracking: {problem}; use --scenario stabilize")
    out = check_output_dir(args.out, "--out")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuaranteeLostWarning)  # reported below, one line
        r = simulate_from_spec(d, scenario, variant=args.controller, noise=args.noise,
                               steps=args.steps, solver=args.solver, seed=args.seed,
                               progress=True)
    out.mkdir(parents=True, exist_ok=True)
    m = r.metrics()
    _write_text(out / "metrics.json", json.dumps(m, indent=2))
    table = plotting.markdown_table(("metric", "value"), m.items())
    _write_text(out / "metrics.md", table)
    # Titles name the scenario: a stabilization run is not "tracking".
    tracking = scenario == "tracking"
    what = "tracking the paper's reference" if tracking else "stabilization to x_e"
    head = f"{args.controller.upper()}, {what}"
    figures = {
        "states.png": plotting.plot_tracking([r], f"{head}: states", plant=plant),
        "errors.png": plotting.plot_tracking(
            [r], f"{head}: {'tracking errors x − x_r' if tracking else 'deviation x − x_e'}",
            errors=True, plant=plant),
        "inputs.png": plotting.plot_inputs([r], title=f"{head}: inputs", plant=plant),
        "cost.png": plotting.plot_cost([r], f"{head}: optimal cost", plant=plant),
    }
    if plant.ntheta:
        figures["estimates.png"] = plotting.plot_estimates(
            [r], title=f"{head}: parameter estimates", plant=plant)
    for name, fig in figures.items():
        _save_figure(fig, out / name)
    print(table)
    print(f"wrote metrics.json, metrics.md and {len(figures)} plots "
          f"({', '.join(figures)}) to {out}/")
    line = guarantee_line(r, m, EXIT_VIOLATED)
    if line is not None:
        sys.stdout.flush()
        print(line, file=sys.stderr)
    return EXIT_VIOLATED if (m["state_violations"] or m["input_violations"]
                             or m.get("path_violations")) else 0


# --------------------------------------------------------------------------- reproduce
def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import reproduce
    check_output_dir(args.out, "--out")
    factory_note(args.spec)
    reproduce(args.out, args.spec, steps=args.steps, progress=True)
    print(f"figures and claims.md written to {args.out}/")
    return 0


# --------------------------------------------------------------------------- campaign
def _cmd_campaign(args: argparse.Namespace) -> int:
    try:
        from . import campaign as campaign_mod
    except ImportError as exc:  # pragma: no cover
        raise UsageError(f"campaigns are not available: {exc}") from exc
    from .design import Design

    scenario = _scenario(args.scenario)
    if scenario == "stabilize":  # the library's name (kept: resumable folders compare it)
        scenario = "regulation"
    out = check_output_dir(args.out, "--out")
    d = Design.load(args.design, trusted=args.trust)
    spread = args.x0_spread if len(args.x0_spread) > 1 else args.x0_spread[0]
    jobs = args.jobs
    if not args.scheduler:
        jobs = capped_jobs(args.jobs, args.runs)
    try:
        with warnings.catch_warnings():
            # Failed runs get the one warning line below, not the library's warning too.
            warnings.simplefilter("ignore", campaign_mod.FailedRunsWarning)
            res = campaign_mod.campaign(
                d, args.runs, seed=args.seed, variant=args.controller, n_jobs=jobs,
                backend="dask" if args.scheduler else "loky", scheduler=args.scheduler,
                out_dir=out, n_steps=args.steps, scenario=scenario, solver=args.solver,
                x0_spread=spread)
    except KeyboardInterrupt as exc:
        n = getattr(exc, "n_saved", None)  # a CampaignInterrupted carries the count
        if n is None:  # interrupted before the campaign's handler: count what is on disk
            n = campaign_mod.saved_runs(out, args.runs)
        sys.stdout.flush()
        print(f"interrupted: {n} of {args.runs} runs saved in {out}; rerun the same command "
              f"to resume", file=sys.stderr)
        return _interrupted_code()
    except ValueError as exc:  # the campaign's option checks (before anything is written)
        raise UsageError(f"campaign: {cli_words(str(exc))}") from exc
    except campaign_mod.CampaignLockedError as exc:
        raise UsageError(str(exc)) from exc
    print(res.to_markdown())
    s = res.summary
    if s.get("runs_without_guarantee"):
        print(f"warning: {s['runs_without_guarantee']} of {s['n_runs']} runs had steps "
              f"without the tube guarantee ({s['steps_without_guarantee']} steps in all); "
              f"{s['runs_with_state_violation']} runs violated X, "
              f"{s['runs_with_input_violation']} U", file=sys.stderr)
    if s.get("n_failed"):
        print(f"warning: {s['n_failed']} runs failed (listed in {out}/summary.md); rerun "
              f"the same command to retry them", file=sys.stderr)
    if s.get("n_beyond"):
        print(f"note: {s['n_beyond']} more runs (index >= {args.runs}) are saved in "
              f"{out}/runs.jsonl and kept; this report covers --runs {args.runs}",
              file=sys.stderr)
    return 0


def _interrupted_code() -> int:
    """128 + the signal that stopped the command: 143 after SIGTERM, else 130."""
    return EXIT_TERMINATED if terminated() else EXIT_INTERRUPTED


# --------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser (also used to render ``--help``)."""
    p = _Parser(
        prog="lbnmpc", description=_para(
            "Learning-based nonlinear MPC with convex tubes: offline design from a TOML "
            "spec, verification, closed-loop simulation, the paper's experiments."),
        epilog=EXIT_CODES_EPILOG)
    p.add_argument("--version", action="version", version=f"lbnmpc {__version__}",
                   help="print the package version and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    d = sub.add_parser("design", help="run the offline stage of a spec into a design file",
                       epilog=_para(
                           f"exit codes: 0 written; 2 user error; {EXIT_CHECKS_FAILED} the "
                           "design failed its own checks (listed on stderr; nothing written "
                           "unless --allow-failed-checks). The robust terminal conditions "
                           "of Lemma 1 are reported, not counted as a failure."))
    d.add_argument("spec", help="TOML spec (see examples/two_link.toml)")
    d.add_argument("-o", "--output", default="design.lbn", help="design file to write")
    d.add_argument("--report", default=None,
                   help="report folder (default: the output's name without its suffix + "
                   "'_report', e.g. -o design.lbn writes design_report/)")
    d.add_argument("--allow-failed-checks", action="store_true",
                   help=f"write the design even when its checks fail (exit 0, the failed "
                   f"checks listed on stderr) instead of writing nothing and exiting "
                   f"{EXIT_CHECKS_FAILED}")
    d.add_argument("--quiet", action="store_true", help="no per-stage timing lines")
    d.set_defaults(func=_cmd_design)

    v = sub.add_parser("verify", help="re-check a saved design; exit code 1 on any failure",
                       epilog=_para(
                           "exit codes: 0 every check passed; 1 a check failed; 2 user "
                           "error (bad option or design file). Margins are printed with the "
                           "convention >= 0 holds."))
    v.add_argument("design", help="design file (.lbn)")
    v.add_argument("--trust", action="store_true", help=TRUST_HELP)
    v.add_argument("--samples", type=_POSITIVE, default=20000,
                   help="samples per sampled check, >= 1")
    v.add_argument("--seed", type=_NONNEG, default=0, help="random seed, >= 0")
    v.set_defaults(func=_cmd_verify)

    s = sub.add_parser("simulate", help="closed loop of a design, with plots and metrics",
                       epilog=_para(SIMULATE_EPILOG))
    s.add_argument("design", help="design file (.lbn)")
    s.add_argument("--trust", action="store_true", help=TRUST_HELP)
    s.add_argument("--scenario", choices=("tracking", "stabilize", *SCENARIO_ALIASES),
                   default="tracking", metavar="{tracking,stabilize}",
                   help="the paper's moving reference, or stabilization to x_e "
                   "('regulation' is a deprecated alias of stabilize)")
    s.add_argument("--controller", choices=("lbnmpc", "nmpc", "ampc"), default="lbnmpc",
                   help="LBNMPC (cost on the learned, constraints on the nominal model), "
                   "NMPC (nominal only), AMPC (learned model for both)")
    s.add_argument("--solver", choices=SOLVER_CHOICES, default=None,
                   help="NLP solver (default: the spec's simulation.solver)")
    s.add_argument("--noise", type=_nonneg_float, default=0.0,
                   help="std of Gaussian noise on the measured velocities, >= 0")
    s.add_argument("--steps", type=_POSITIVE, default=None,
                   help="samples, >= 1 (default: the spec's simulation.steps)")
    s.add_argument("--seed", type=_NONNEG, default=0, help="noise seed, >= 0")
    s.add_argument("--out", required=True,
                   help="output folder (created; metrics.json, metrics.md, plots)")
    s.set_defaults(func=_cmd_simulate)

    r = sub.add_parser("reproduce", help="all experiments of the paper's Section 4")
    r.add_argument("--out", default="results", help="output folder")
    r.add_argument("--spec", default=None, help="spec (default: the built-in two_link.toml)")
    r.add_argument("--steps", type=_POSITIVE, default=None,
                   help="samples per run, >= 1 (default: the spec's simulation.steps)")
    r.set_defaults(func=_cmd_reproduce)

    c = sub.add_parser("campaign", help="Monte Carlo closed loops over θ, disturbances, x0",
                       epilog=_para(
                           "exit codes: 0 done; 2 user error (bad option or design file, or "
                           "the output folder is in use by another campaign); 130 "
                           "interrupted: the finished runs are saved in --out and the same "
                           "command resumes."))
    c.add_argument("design", help="design file (.lbn)")
    c.add_argument("--trust", action="store_true", help=TRUST_HELP)
    c.add_argument("--runs", type=_POSITIVE, default=100, help="number of closed loops")
    c.add_argument("--jobs", type=_jobs, default=1,
                   help="local worker processes (-1: one per CPU)")
    c.add_argument("--scheduler", default=None, help="Dask scheduler address (a cluster)")
    c.add_argument("--controller", choices=("lbnmpc", "nmpc", "ampc"), default="lbnmpc",
                   help="controller variant")
    c.add_argument("--steps", type=_POSITIVE, default=300, help="samples per run")
    c.add_argument("--scenario", choices=("tracking", "stabilize", *SCENARIO_ALIASES),
                   default="tracking", metavar="{tracking,stabilize}",
                   help="the paper's moving reference, or stabilization to x_e "
                   "('regulation' is a deprecated alias of stabilize)")
    c.add_argument("--solver", choices=SOLVER_CHOICES, default="auto",
                   help="NLP solver (default: auto, as the controller)")
    c.add_argument("--x0-spread", type=_nonneg_float, nargs="+", default=[0.02],
                   help="half-widths of the box around x_r(0) the initial states are drawn "
                   "in (one value, or one per state)")
    c.add_argument("--seed", type=_NONNEG, default=0, help="campaign seed, >= 0")
    c.add_argument("--out", required=True, help="output folder (resumable)")
    c.set_defaults(func=_cmd_campaign)
    cli_knobs.add_parser(sub, _para)
    return p


# --------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lbnmpc`` command.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code (see :data:`EXIT_CODES_EPILOG`): a user error is one line
        ``error: ...`` on stderr and 2; an internal error propagates with its
        traceback (exit code 1). Ctrl-C gives 130 (also when CasADi wraps it in a
        ``SystemError``), SIGTERM 143: while the command runs, a SIGTERM handler raises
        ``KeyboardInterrupt`` (a campaign saves its runs); the previous handler is
        restored on return. Warnings are one line each.
    """
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or a one-line argument error (2)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    SIGNALS.clear()
    old_term = on_signal(signal.SIGTERM, raise_interrupt)
    try:
        with progress_for_logs(), one_line_warnings():
            return int(args.func(args))
    except KeyboardInterrupt:
        sys.stdout.flush()
        print("interrupted", file=sys.stderr)
        return _interrupted_code()
    except BrokenPipeError:  # stdout closed early (``| head``): not an error to report
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes it
        return EXIT_BROKEN_PIPE
    except Exception as exc:
        from .campaign.worker import interrupted_by

        if interrupted_by(exc):  # CasADi turned the Ctrl-C into a SystemError
            sys.stdout.flush()
            print("interrupted", file=sys.stderr)
            return _interrupted_code()
        msg = user_error(exc, getattr(args, "spec", None))
        if msg is None or os.environ.get(TRACEBACK_ENV) == "1":
            raise
        sys.stdout.flush()
        print("error: " + " ".join(msg.split()), file=sys.stderr)
        return EXIT_USAGE
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
