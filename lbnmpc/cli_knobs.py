"""``lbnmpc knobs SPEC``: the smallest change of one knob that makes Lemma 1's terminal
step hold, measured by re-designs (:func:`lbnmpc.knobs.knob_search`)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import Any

from ._atomic import check_output_file, write_text
from ._cli_io import factory_note
from .knobs import KNOBS

#: Exit code when no change of the knobs tried makes the terminal step hold.
EXIT_NO_KNOB = 1


def _knob_list(text: str) -> tuple[str, ...]:
    names = tuple(k.strip() for k in text.split(",") if k.strip())
    bad = [k for k in names if k not in KNOBS]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"{(bad or [text])[0]!r} is not a knob: give a comma-separated list of "
            f"{', '.join(KNOBS)}")
    return names


def add_parser(sub: Any, para: Callable[[str], str]) -> None:
    """The ``knobs`` subcommand on the CLI's subparsers ``sub``.

    Parameters
    ----------
    sub : argparse subparsers action
    para : callable
        The CLI's paragraph formatter for the epilog.
    """
    values = "; ".join(f"{n} {', '.join(map(str, v))}" for n, v in KNOBS.items())
    k = sub.add_parser(
        "knobs", help="re-design a spec one knob at a time until Lemma 1's terminal step "
        "holds", epilog=para(
            f"Each try is a whole design (a search takes minutes; a line per try as it "
            f"goes). Knobs, smallest change first: {values}. "
            f"exit codes: 0 the spec's design holds or a change that holds was found; "
            f"{EXIT_NO_KNOB} none of the changes tried holds; 2 user error."))
    k.add_argument("spec", help="TOML spec (see examples/cart_pole.toml)")
    k.add_argument("--knobs", type=_knob_list, default=tuple(KNOBS),
                   help=f"comma-separated knobs to try, in order (default: "
                   f"{','.join(KNOBS)})")
    k.add_argument("--json", default=None, help="also write every try to this JSON file")
    k.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``lbnmpc knobs`` (the output file is checked before the first design).

    Parameters
    ----------
    args : argparse.Namespace
        ``spec``, ``knobs``, ``json``.

    Returns
    -------
    int
        0 or :data:`EXIT_NO_KNOB`.

    Raises
    ------
    ValueError
        For a spec without the parameter box a Θ knob needs (a one-line user error).
    """
    from .knobs import knob_search
    from .spec import load_spec

    factory_note(args.spec)
    spec = load_spec(args.spec)
    out = None if args.json is None else check_output_file(args.json, "--json")
    r = knob_search(spec, args.knobs, on_try=lambda t: print(
        f"{t.change()}: {t.verdict()} ({t.seconds:.1f} s)", flush=True))
    f = r.first_that_holds
    print("smallest change that holds: " + ("— (holds with the defaults)" if r.default.holds
                                            else "none of these" if f is None
                                            else f.change()))
    if out is not None:
        write_text(out, json.dumps({"spec": str(args.spec), **r.to_dict()}, indent=1,
                                   default=float) + "\n")
    return 0 if (r.default.holds or f is not None) else EXIT_NO_KNOB
