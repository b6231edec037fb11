"""Command line: ``splintcad build | batch | measure | analyse | optimize | example``.

Exit codes: 0 done, 2 bad input or usage (``splintcad: error: ...``), 1 an
internal error (a bug: the traceback is saved to a file whose path is printed),
130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

from . import __version__, progress
from .errors import Interrupted, SplintError
from .guard import overrun_message, run_bounded
from .io import OutputFolder, to_json
from .options import add_design_arguments, design_overrides
from .params import DesignParams
from .progress import Display

# The pipeline, the batch and the lattice commands import the CAD stack or
# trimesh/scipy: they are imported inside the commands that need them, so
# `splintcad --version` and `--help` import only argparse, numpy and the parameters.

EXIT_OK, EXIT_BUG, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(SplintError):
    """Arguments that do not fit together (exit 2)."""


class _Parser(argparse.ArgumentParser):
    """argparse with splintcad's error line: ``splintcad: error: <problem>``, exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        self.exit(EXIT_INPUT, f"splintcad: error: {message}\n")


def _params(args: argparse.Namespace):
    """DesignParams from --config and the design flags (flags win)."""
    overrides = design_overrides(args)
    if args.config:
        return DesignParams.from_toml(args.config, **overrides)
    try:
        return DesignParams().replace(**overrides)
    except (TypeError, ValueError) as exc:
        raise SplintError(str(exc)) from exc


def _display(args: argparse.Namespace):
    return Display(enabled=not args.quiet, stream="stderr" if args.json else "stdout", quiet=args.quiet)


def cmd_build(args: argparse.Namespace) -> int:
    from .batch import summary_row
    from .pipeline import EXAMPLE, build

    if args.example and args.scan is not None:
        raise UsageError("give a SCAN file or --example, not both")
    if not args.example and args.scan is None:
        raise UsageError("give a SCAN file (STL, OBJ or PLY) or --example")
    source = EXAMPLE if args.example else args.scan
    params = _params(args)
    with _display(args) as display, progress.listening(display):
        report = _report_of(build(source, args.output, params, progress=display.log,
                                  max_seconds=args.max_seconds))
        if args.verbose:
            for line in _details(report):
                display.log(line)
    if args.json:
        row = summary_row(report, scan=str(source), outdir=str(args.output))
        print(to_json({**row, "outputs": report.get("outputs", [])}, indent=2))
    return EXIT_OK


def _details(report: dict) -> list[str]:
    """--verbose lines: the time of every step and write, each stage's own breakdown, the solid's method."""
    def times(d: dict) -> str:
        return ", ".join(f"{k} {v:.2f} s" for k, v in d.items() if isinstance(v, (int, float)))

    lines = [f"timings: {times(report.get('timings_s', {}))}"]
    for name, facts in (report.get("stages") or {}).items():
        if isinstance(facts, dict) and isinstance(facts.get("seconds"), dict):
            lines.append(f"{name} steps: {times(facts['seconds'])}")
        if isinstance(facts, dict) and facts.get("method"):
            lines.append(f"{name} method: {facts['method']}")
        for attempt in (facts.get("failed_attempts") or []) if isinstance(facts, dict) else []:
            lines.append(f"{name} failed attempt: {attempt}")
    return lines


def _report_of(result) -> dict:
    """The report dict of pipeline.build's result (a BuildResult, or the older (state, report) pair)."""
    return result.report if hasattr(result, "report") else result[1]


def cmd_batch(args: argparse.Namespace) -> int:
    from .batch import collect_jobs, run_batch, status_exit_code

    params = _params(args)
    jobs = collect_jobs(args.inputs, params, example=args.example)
    if not jobs:
        raise UsageError(f"no scans found in {' '.join(args.inputs) or '--example'} (STL, OBJ or PLY)")
    if args.jobs < 1:
        raise UsageError("--jobs must be at least 1")
    with _display(args) as display:
        summary = run_batch(jobs, args.output, workers=args.jobs, dask=args.dask, force=args.force,
                            max_seconds=args.max_seconds, listener=display, log=display.log)
    if args.verbose:
        for row in summary["rows"]:
            if row.get("traceback"):
                display.log(f"{row['name']}: {row['traceback']}")
    if args.json:
        print(to_json(summary, indent=2))
    elif not args.quiet:
        counts = summary["counts"]
        print(f"{counts['ok']} built, {counts['skipped']} skipped (up to date), {counts['failed']} failed; "
              f"summary in {Path(args.output) / 'batch.csv'}", file=sys.stderr if args.json else sys.stdout)
    return status_exit_code(summary)


def cmd_measure(args: argparse.Namespace) -> int:
    from .commands import measure_lattice

    return measure_lattice(args.lattice, args.bar_radius, args.json)


def cmd_analyse(args: argparse.Namespace) -> int:
    from .commands import analyse_lattice_file

    return analyse_lattice_file(args.lattice, args.bar_radius, args.json)


def cmd_optimize(args: argparse.Namespace) -> int:
    from .commands import optimize_draft

    return optimize_draft(args.draft, args.output, args.bar_radius, args.mode)


def cmd_example(args: argparse.Namespace) -> int:
    from .commands import write_example

    return write_example(args.output, args.seed)


def parser() -> argparse.ArgumentParser:
    top = _Parser(prog="splintcad", description="Turn a 3D limb scan into a print-ready lattice splint.",
                  epilog="exit codes: 0 done, 2 bad input or usage, 1 internal error (please report it)")
    top.add_argument("--version", action="version", version=f"splintcad {__version__}")
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")

    output = _Parser(add_help=False)
    g = output.add_argument_group("output")
    g.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    g.add_argument("-v", "--verbose", action="store_true", help="print more detail (timings of every step)")
    g.add_argument("--json", action="store_true", help="print the summary as JSON on stdout (progress on stderr)")

    b = sub.add_parser("build", parents=[output], help="scan -> lattice splint (splint.step, top/bottom.stl, ...)",
                       description="Build the splint of one scan into an output folder.")
    b.add_argument("scan", nargs="?", help="scan file: STL, OBJ or PLY")
    b.add_argument("--example", action="store_true", help="use the built-in synthetic forearm")
    b.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    add_design_arguments(b)
    b.add_argument("--max-seconds", type=_positive_seconds, default=None, metavar="S",
                   help="stop the build with an error after S seconds (default: no limit)")
    b.set_defaults(parser=b, run=cmd_build)

    t = sub.add_parser("batch", parents=[output], help="many scans: a folder, a glob or a CSV/TOML manifest",
                       description="Build many splints, one output folder per scan under OUTPUT, with a "
                                   "summary in OUTPUT/batch.csv and batch.json. A scan whose outputs are "
                                   "complete and whose scan and parameters are unchanged is skipped.")
    t.add_argument("inputs", nargs="*", metavar="INPUT",
                   help="scan files, folders of scans, globs ('scans/*.stl') or manifests (.csv, .toml)")
    t.add_argument("--example", action="store_true", help="add the built-in synthetic forearm")
    t.add_argument("-o", "--output", type=Path, required=True, help="output folder (one sub-folder per scan)")
    t.add_argument("-j", "--jobs", type=int, default=1, help="worker processes, one build each (default 1)")
    t.add_argument("--dask", metavar="ADDRESS",
                   help="run on a dask.distributed scheduler (e.g. tcp://host:8786) instead of local processes")
    t.add_argument("--force", action="store_true", help="rebuild scans that are up to date")
    t.add_argument("--max-seconds", type=_positive_seconds, default=None, metavar="S",
                   help="fail a scan whose build runs past S seconds (default: no limit)")
    add_design_arguments(t)
    t.set_defaults(parser=t, run=cmd_batch)

    m = sub.add_parser("measure", help="measures of a lattice OBJ (closed holes, open area, quality)")
    m.add_argument("lattice", type=Path)
    m.add_argument("--bar-radius", type=float, default=2.0, help="bar radius, mm (default 2)")
    m.add_argument("--json", action="store_true", help="print JSON")
    m.set_defaults(run=cmd_measure)

    a = sub.add_parser("analyse", help="strength (N/mm, yield load, safety factor) and ventilation of a lattice OBJ")
    a.add_argument("lattice", type=Path)
    a.add_argument("--bar-radius", type=float, default=2.0, help="bar radius, mm (default 2)")
    a.add_argument("--json", action="store_true", help="print JSON")
    a.set_defaults(run=cmd_analyse)

    o = sub.add_parser("optimize", help="optimise a draft lattice OBJ (the paper's step 2)")
    o.add_argument("draft", type=Path)
    o.add_argument("-o", "--output", type=Path, required=True, help="output OBJ")
    o.add_argument("--bar-radius", type=float, default=2.0, help="bar radius, mm (default 2)")
    o.add_argument("--mode", choices=("default", "faithful"), default="default")
    o.set_defaults(run=cmd_optimize)

    e = sub.add_parser("example", help="write the built-in synthetic forearm scan")
    e.add_argument("-o", "--output", type=Path, required=True, help="output STL/OBJ/PLY")
    e.add_argument("--seed", type=int, default=0)
    e.set_defaults(run=cmd_example)
    return top


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a positive number of seconds")
    return value


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (argparse's own usage errors exit 2 directly)."""
    p = parser()
    args = p.parse_args(argv)
    if args.command == "build" and args.max_seconds is not None:
        return _bounded_build(args, p)
    return _run(args, p)


def _bounded_build(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    """``build --max-seconds``: the build runs in a child process that is killed when it overruns its
    budget inside a long C++ call (where the budget cannot be noticed), leaving ``OUT`` untouched."""
    out = Path(os.path.realpath(args.output))
    missing = [d for d in [out, *out.parents] if not d.exists()]  # folders the build may make
    t0 = time.monotonic()
    outcome = run_bounded(lambda: _run(args, p), args.max_seconds)
    if not outcome.killed:
        if isinstance(outcome.value, int):
            return outcome.value
        code = outcome.exit_code  # the child died without a value: a crash in a library
        return 128 - code if code < 0 else code or EXIT_BUG
    OutputFolder(out).remove_leftovers()  # the killed build's staging folder
    for d in missing:  # deepest first; only while empty
        with contextlib.suppress(OSError):
            d.rmdir()
    label = "built-in example" if args.example else args.scan
    print(f"splintcad: error: {label}: {overrun_message(args.max_seconds, '--max-seconds', time.monotonic() - t0)}",
          file=sys.stderr)
    return EXIT_INPUT


def _run(args: argparse.Namespace, p: argparse.ArgumentParser) -> int:
    """Run the parsed command, turning every failure into its exit code and one message."""
    try:
        return args.run(args)
    except UsageError as exc:
        getattr(args, "parser", p).print_usage(sys.stderr)
        print(f"splintcad: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except SplintError as exc:
        print(f"splintcad: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # the reader of our output went away (e.g. `| head`)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + 13
    except OSError as exc:  # the file system refused: a path to change, not a bug
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"splintcad: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    except Interrupted as exc:  # a signal (SIGINT, SIGTERM, SIGHUP) during a build
        print(f"splintcad: {exc}", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("splintcad: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - anything else is a bug of ours
        return internal_error(exc)


def internal_error(exc: BaseException) -> int:
    """Report a bug: one short message, the traceback saved to a file; returns exit code 1."""
    path = Path(tempfile.gettempdir()) / f"splintcad-crash-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.txt"
    text = (f"splintcad {__version__}, python {sys.version.split()[0]}, argv {sys.argv}\n"
            + "".join(traceback.format_exception(exc)))
    try:
        path.write_text(text)
        where = f"the traceback is in {path}"
    except OSError:
        where = "the traceback follows:\n" + text
    print(f"splintcad: internal error: {type(exc).__name__}: {exc}\n"
          f"This is a bug in splintcad; please report it with the command you ran; {where}", file=sys.stderr)
    return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
