"""``recogpose bench [NAME] [ARGS...]``: list or run the benchmark scripts of the checkout.

The benchmarks live in ``benchmarks/bench_<name>.py`` of the source tree (they are not
installed as package data); each prints its figures and writes ``docs/bench/<name>.md``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from recogpose_core import InputError

__all__ = ["register", "benchmarks_dir", "available_benchmarks"]


def benchmarks_dir(start: Path | None = None) -> Path | None:
    """The ``benchmarks/`` folder of the checkout this package runs from, or of ``cwd``."""
    here = Path(__file__).resolve().parent.parent
    for root in ([start] if start else []) + [Path.cwd(), here]:
        d = Path(root) / "benchmarks"
        if d.is_dir() and any(d.glob("bench_*.py")):
            return d
    return None


def available_benchmarks(d: Path) -> list[str]:
    return sorted(p.stem[len("bench_"):] for p in d.glob("bench_*.py"))


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "bench",
        help="run the benchmarks",
        description="Without NAME: list the benchmarks. With NAME: run benchmarks/bench_NAME.py "
        "with the remaining arguments (e.g. `recogpose bench tracking --fast`).",
    )
    p.add_argument("name", nargs="?", help="benchmark to run (see the list)")
    p.add_argument("args", nargs=argparse.REMAINDER, help="arguments passed to the benchmark script")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    d = benchmarks_dir()
    if d is None:
        raise InputError("no benchmarks/ folder found: the benchmarks ship with the source checkout; "
                         "run `recogpose bench` from a clone of the repository")
    names = available_benchmarks(d)
    if not args.name:
        print(f"benchmarks in {d}:")
        for n in names:
            print(f"  {n}")
        return 0
    if args.name not in names:
        raise InputError(f"unknown benchmark {args.name!r}; available: {', '.join(names)}")
    return subprocess.call([sys.executable, str(d / f"bench_{args.name}.py"), *args.args], cwd=d.parent)
