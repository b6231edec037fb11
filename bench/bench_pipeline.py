"""Time of each pipeline stage on the built-in example and the real wrist scan.

    .venv/bin/python bench/bench_pipeline.py [--runs 3] [--stages draft|all] [--only example|wrist]

Prints the median of ``--runs`` runs per stage (s), of the CPU time per stage
(s, this process and all its worker processes: comparable when the machine is shared), the
splint stage's own steps, and the lattice measures; and the time of a fixed reference workload
(:mod:`reference`) before and after the runs, which shows how fast the machine was meanwhile.
Each run's total is listed too: the spread of a few runs shows how far their median can be trusted.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import time
from pathlib import Path

from reference import pair_seconds, reference_seconds

from splintcad.lattice.measure import measure
from splintcad.params import DesignParams
from splintcad.pipeline import DRAFT_STAGES, EXAMPLE, STAGES, BuildState, run_stages

WRIST = Path(__file__).resolve().parents[2] / "shared" / "data" / "wrist_scan.obj"


def _live_children_cpu() -> float:
    """CPU seconds of this process's children not yet reaped (Linux ``/proc``; 0 elsewhere).

    A finished pool may be left to exit on its own, so its workers are reaped during a later
    stage: counted here while they live, their CPU stays with the stage that used it.
    """
    me, tick, total = os.getpid(), os.sysconf("SC_CLK_TCK"), 0.0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue  # gone meanwhile
        if int(fields[1]) == me:  # ppid; then utime and stime (fields 14 and 15 of stat)
            total += (int(fields[11]) + int(fields[12])) / tick
    return total


def _cpu_timed(run, name: str, into: dict):
    """The stage ``run``, recording the CPU seconds it took (this process and its workers) in ``into``."""
    def timed(state):
        def now() -> float:
            child = resource.getrusage(resource.RUSAGE_CHILDREN)
            return time.process_time() + child.ru_utime + child.ru_stime + _live_children_cpu()
        start = now()
        try:
            return run(state)
        finally:
            into[name] = now() - start
    return timed


def _reference() -> str:
    return f"{reference_seconds():.3f} s, {pair_seconds():.3f} s on both cores at once"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--stages", choices=("draft", "all"), default="all")
    ap.add_argument("--only", choices=("example", "wrist"), default=None)
    args = ap.parse_args()
    stages = DRAFT_STAGES if args.stages == "draft" else STAGES
    sources = ([EXAMPLE] if args.only != "wrist" else []) + \
              ([str(WRIST)] if WRIST.is_file() and args.only != "example" else [])
    print(f"reference workload before the runs: {_reference()}")
    for source in sources:
        times: dict[str, list[float]] = {}
        cpu: dict[str, list[float]] = {}
        steps: dict[str, list[float]] = {}
        loads, lines = [], []
        for k in range(args.runs):
            stage_cpu: dict[str, float] = {}
            timed = [(name, _cpu_timed(run, name, stage_cpu)) for name, run in stages]
            state, report = run_stages(BuildState(source, DesignParams()), timed, progress=None)
            loads.append(os.getloadavg()[0])
            for name, t in report["timings_s"].items():
                times.setdefault(name, []).append(t)
                cpu.setdefault(name, []).append(stage_cpu.get(name, float("nan")))
            for name, t in report["stages"].get("splint", {}).get("seconds", {}).items():
                steps.setdefault(name, []).append(t)
            timings = report["timings_s"]
            lines.append(f"  run {k + 1}: total {sum(timings.values()):.2f} s (cpu {sum(stage_cpu.values()):.2f} s)"
                         + (f", splint {timings['splint']:.2f} s" if "splint" in timings else ""))
        label = "built-in example" if source == EXAMPLE else Path(source).name
        print(f"\n{label}: median of {args.runs} runs (load average {statistics.median(loads):.1f} on "
              f"{os.cpu_count()} cores)")
        print("\n".join(lines))
        print(f"  {'stage':<10} {'wall':>7}   {'cpu':>7}")
        for name, ts in times.items():
            print(f"  {name:<10} {statistics.median(ts):7.2f} s {statistics.median(cpu[name]):7.2f} s")
        print(f"  {'total':<10} {sum(statistics.median(ts) for ts in times.values()):7.2f} s "
              f"{sum(statistics.median(c) for c in cpu.values()):7.2f} s")
        if steps:
            print("  splint steps (wall): " + ", ".join(f"{k} {statistics.median(v):.2f} s" for k, v in steps.items()))
        print(f"  draft:   {measure(state.draft).summary()}")
        print(f"  lattice: {measure(state.lattice).summary()}")
    print(f"\nreference workload after the runs: {_reference()}")


if __name__ == "__main__":
    main()
