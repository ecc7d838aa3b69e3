"""List the benchmarks, or run one by name with its own options.

Benchmarks are the scripts in the source checkout's examples/benchmarks/ (or the folder --dir or
$MONOCLOTH_BENCHMARKS names); each prints a table of ratios measured side by side in one run and
writes JSON. A name is the script's file name without "bench_" and ".py" (splat, body, cloth, …).
Everything after the name goes to the script (use '--' before options that monocloth itself knows).
The exit status is the script's.

examples:
  monocloth bench                                  # list them, with what each measures
  monocloth bench splat --device cuda              # python examples/benchmarks/bench_splat.py --device cuda
  monocloth bench transfer_refine -- --help        # the script's own options
"""

from __future__ import annotations

import argparse
import ast
import os
import subprocess
import sys
from pathlib import Path

from monocloth_warp.errors import UserError

from ._command import Command

ENV = "MONOCLOTH_BENCHMARKS"


def benchmark_dir(given: Path | None) -> Path:
    """The benchmarks folder: ``given``, else ``$MONOCLOTH_BENCHMARKS``, else the checkout's ``examples/benchmarks``."""
    import monocloth_warp

    if given is None and os.environ.get(ENV):
        given = Path(os.environ[ENV])
    folder = given if given is not None else Path(monocloth_warp.__file__).resolve().parents[1] / "examples/benchmarks"
    if not folder.is_dir():
        raise UserError(
            f"no benchmarks folder at {folder}: the benchmarks are scripts in a source checkout's "
            f"examples/benchmarks/ (pass --dir or set ${ENV} to their folder)"
        )
    return folder


def benchmarks(folder: Path) -> dict[str, Path]:
    """Benchmark name → script, sorted by name."""
    scripts = {p.stem.removeprefix("bench_"): p for p in folder.glob("*.py") if not p.name.startswith("_")}
    return dict(sorted(scripts.items()))


def summary(script: Path) -> str:
    """The first line of a script's docstring (read, not imported)."""
    try:
        doc = ast.get_docstring(ast.parse(script.read_text()))
    except (OSError, SyntaxError, UnicodeDecodeError):
        doc = None
    return doc.strip().splitlines()[0] if doc else ""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", nargs="?", help="the benchmark to run (none: list them)")
    p.add_argument("script_args", nargs=argparse.REMAINDER, metavar="ARGS", help="options passed to the script")
    p.add_argument("--dir", type=Path, metavar="DIR", help=f"benchmarks folder (default: ${ENV} or the checkout's)")


def run(args: argparse.Namespace) -> int:
    found = benchmarks(benchmark_dir(args.dir))
    if args.name is None:
        width = max((len(n) for n in found), default=0)
        for name, script in found.items():
            print(f"{name:<{width}}  {summary(script)}")
        return 0
    name = args.name.removeprefix("bench_").removesuffix(".py")
    if name not in found:
        raise UserError(f"no benchmark {args.name!r}; expected one of {', '.join(found)}")
    script_args = args.script_args[1:] if args.script_args[:1] == ["--"] else args.script_args
    sys.stdout.flush()
    return subprocess.run([sys.executable, str(found[name]), *script_args], check=False).returncode


COMMAND = Command("bench", "list or run the benchmarks (examples/benchmarks)", add_arguments, run, __doc__, order=80)
