"""Command line: ``python -m tlfsd_torch demo`` (more subcommands come with the integrations)."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tlfsd_torch", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("demo", help="run the paper's Fig. 1 experiment, print a table and write its figure")
    p.add_argument("--out", default="out", help="folder for the figure (default: out)")
    args = parser.parse_args(argv)
    if args.cmd == "demo":
        from .demo import run_demo

        run_demo(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
