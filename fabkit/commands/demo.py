"""``fabkit demo [--out DIR]``: run every working stage on the built-in example."""

from __future__ import annotations

import argparse

from ..cli import add_quiet


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run every stage on the built-in example",
        description="Generate the built-in C-mesh and run every stage of the toolkit on it, "
        "writing the results into --out.",
    )
    p.add_argument("--out", default="fabkit-demo", help="output folder (default ./fabkit-demo)")
    p.add_argument(
        "--only", action="append", metavar="STAGE", help="run only this stage (repeatable)"
    )
    add_quiet(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..demo import run_demo

    for line in run_demo(args.out, args.only):
        print(line)
    return 0
