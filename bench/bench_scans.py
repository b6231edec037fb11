"""Stage times on every development scan in ../shared/data/scans/ (and the paper's wrist).

    .venv/bin/python bench/bench_scans.py [--runs 3] [--stages draft|all] [SCAN ...]

For each scan: the median over ``--runs`` runs of each stage's time (s) and,
below it, the stage's CPU time in this process (s; on a machine shared with
other work the CPU time is the steadier figure; worker processes, such as the
solid stage's, are in the ``children`` total once they have ended), the
stage a failing build stopped at and why, and the wrist's offset + trim +
remesh sum (the speed target: 5 s; every scan's whole build: 90 s, on the
2-core machine, idle: the load average at the start is printed). ``hand_forearm_handmold.stl``
runs with ``scale_mm_per_unit=0.1`` (it has no unit); ``transhumeral_positive_sts.stl`` (a
socket shell) stops at load by design.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import time
from pathlib import Path

from splintcad.errors import SplintError
from splintcad.lattice.measure import measure
from splintcad.params import DesignParams
from splintcad.pipeline import DRAFT_STAGES, STAGES, BuildState

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
SCALES = {"hand_forearm_handmold.stl": 0.1}


def run(path: Path, stages, runs: int) -> None:
    params = DesignParams(scale_mm_per_unit=SCALES.get(path.name))
    times: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {}
    for _ in range(runs):
        state = BuildState(str(path), params)
        report: dict = {"timings_s": {}}
        failed = ""
        start, cpu_start = time.perf_counter(), time.process_time()
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        for name, stage in stages:
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                stage(state)
            except SplintError as exc:
                failed = f"{name}: {exc}"
                break
            report["timings_s"][name] = time.perf_counter() - t0
            cpu.setdefault(name, []).append(time.process_time() - c0)
        total = time.perf_counter() - start
        for name, t in report["timings_s"].items():
            times.setdefault(name, []).append(t)
        times.setdefault("total", []).append(total)
        cpu.setdefault("total", []).append(time.process_time() - cpu_start)
        ended = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu.setdefault("children", []).append(ended.ru_utime + ended.ru_stime - children.ru_utime - children.ru_stime)
        if failed:
            break
    med = {name: statistics.median(ts) for name, ts in times.items()}
    line = "  ".join(f"{n} {t:6.2f}" for n, t in med.items())
    print(f"{path.name:<32} {line}")
    cpu_line = "  ".join(f"{n} {statistics.median(ts):6.2f}" for n, ts in cpu.items())
    print(f"{'  cpu s':<32} {cpu_line}")
    if failed:
        print(f"{'':<32} stopped in {failed[:300]}")
    elif state.lattice is not None:
        print(f"{'':<32} {measure(state.lattice).summary()}")
    if "total" in med and not failed and len(stages) == len(STAGES):
        print(f"{'':<32} whole build {med['total']:.1f} s (target 90 s): "
              f"{'met' if med['total'] <= 90 else 'over'}")
    if path.name == "wrist_scan.obj":
        otr = sum(med.get(n, 0.0) for n in ("offset", "trim", "remesh"))
        print(f"{'':<32} offset + trim + remesh {otr:.2f} s (target 5 s)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--stages", choices=("draft", "all"), default="all")
    ap.add_argument("scans", nargs="*", type=Path)
    args = ap.parse_args()
    stages = DRAFT_STAGES if args.stages == "draft" else STAGES
    scans = args.scans or sorted((DATA / "scans").glob("*")) + [DATA / "wrist_scan.obj"]
    print(f"median of {args.runs} runs, seconds per stage; load average {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} cores at the start")
    for path in scans:
        if path.is_file():
            run(path, stages, args.runs)


if __name__ == "__main__":
    main()
