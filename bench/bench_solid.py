"""Benchmark: OCCT B-rep (build_solid, node hubs and bisection tree) vs manifold3d mesh union of the same bars.

Prints, per lattice size and method, the median wall time over ``--repeats``
runs made in the same process one after the other (after one untimed warm-up
build), the median CPU time of the same runs (this process and its workers:
comparable when the machine is shared), the manifold3d union's median from the
same runs, and the ratio of the wall times.

    .venv/bin/python bench/bench_solid.py --sizes 200 700 --repeats 3 --methods hubs tree
    .venv/bin/python bench/bench_solid.py --wrist-build --sizes --methods hubs

``--wrist-build`` adds what ``splintcad build`` fuses for the paper's wrist scan
(the pipeline's stages up to ``clearance``: 281 nodes, 793 bars, the 50 rim bars
thicker), the solid stage's own input.

Size 700 is the paper's wrist lattice (../shared/data) when it is present, three
ways: their draft as it is, after our faithful optimiser (258 nodes / 715
edges, as the paper's own optimised lattice) and after our default optimiser
(what ``splintcad build`` fuses). Other sizes are staggered-triangle patches of
a half cylinder at 13 mm spacing (about 3 edges per node).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
from pathlib import Path

import numpy as np

from splintcad.brep.bars import BarSet, prepare_bars
from splintcad.brep.mesh_check import mesh_union
from splintcad.brep.solid import build_solid
from splintcad.lattice.lattice import Lattice, read_lattice
from splintcad.synthetic import cylinder_lattice

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def patch(n_edges: int, spacing: float = 13.0) -> Lattice:
    """A staggered triangle grid on a half cylinder with about ``n_edges`` edges."""
    n = max(3, round(np.sqrt(n_edges / 3.0)))
    return cylinder_lattice(n + 1, n, spacing, (n + 1) * spacing / np.pi)


def lattices_for(size: int) -> list[tuple[str, Lattice]]:
    if size == 700 and (DATA / "wrist_draft_lattice.obj").is_file():
        from splintcad.lattice.optimize import optimize

        draft = read_lattice(DATA / "wrist_draft_lattice.obj")
        return [("wrist draft", draft), ("faithful-opt.", optimize(draft, mode="faithful").lattice),
                ("default-opt.", optimize(draft, mode="default").lattice)]
    return [("cylinder patch", patch(size))]


def wrist_build_bars() -> list[tuple[str, BarSet]]:
    """The bars ``splintcad build`` fuses for the paper's wrist scan (per-bar radii), if the scan is there."""
    scan = DATA / "wrist_scan.obj"
    if not scan.is_file():
        return []
    from splintcad.params import DesignParams
    from splintcad.pipeline import STAGES, BuildState, run_stages

    names = [name for name, _ in STAGES]
    state, _ = run_stages(BuildState(str(scan), DesignParams()), STAGES[:names.index("clearance") + 1], progress=None)
    p = state.params
    return [("wrist build", prepare_bars(state.lattice, p.bar_radius_mm if state.bar_radii is None else state.bar_radii,
                                         p.node_radius if state.node_radii is None else state.node_radii))]


def _cpu() -> float:
    """CPU seconds of this process and its reaped children (the B-rep workers)."""
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + child.ru_utime + child.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="*", default=[200, 700, 2000, 5000])
    ap.add_argument("--wrist-build", action="store_true", help="also the lattice splintcad build fuses for the wrist")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--methods", nargs="+", default=["hubs", "tree"], choices=["hubs", "tree", "auto"])
    args = ap.parse_args()
    # One untimed build first: the first one in a process also pays one-time costs (imports, OCCT's
    # lazy set-up; about 1 s), which the first timed run of the first lattice would otherwise carry.
    build_solid(prepare_bars(patch(50)), method="hubs", workers=args.workers)
    mesh_union(prepare_bars(patch(50)))
    print(f"{'lattice':>15} {'edges':>6} {'bars':>5} {'method':>6} {'occt s':>8} {'cpu s':>6} {'manifold s':>10} "
          f"{'ratio':>6} {'vol diff %':>10} {'solids':>6} valid")
    todo = (wrist_build_bars() if args.wrist_build else []) + [x for size in args.sizes for x in lattices_for(size)]
    for name, lattice in todo:
        bars = lattice if isinstance(lattice, BarSet) else prepare_bars(lattice)
        t_occt: dict[str, list[float]] = {m: [] for m in args.methods}
        c_occt: dict[str, list[float]] = {m: [] for m in args.methods}
        t_mesh, res = [], {}
        for _ in range(args.repeats):
            t = time.perf_counter()
            mesh = mesh_union(bars)
            t_mesh.append(time.perf_counter() - t)
            for m in args.methods:
                t, c = time.perf_counter(), _cpu()
                try:
                    res[m] = build_solid(bars, method=m, workers=args.workers)
                except Exception as exc:  # noqa: BLE001 - report a failed method, go on with the others
                    res[m] = exc
                t_occt[m].append(time.perf_counter() - t)
                c_occt[m].append(_cpu() - c)
        man = statistics.median(t_mesh)
        for m in args.methods:
            occt, r, cpu = statistics.median(t_occt[m]), res[m], statistics.median(c_occt[m])
            runs = ", ".join(f"{x:.1f}" for x in t_occt[m])
            if isinstance(r, Exception):
                print(f"{name:>15} {len(lattice.edges):>6} {len(bars.edges):>5} {m:>6} {occt:>8.1f} {cpu:>6.1f} "
                      f"{man:>10.2f} {occt / man:>6.1f}  FAILED: {str(r).splitlines()[0]}", flush=True)
                continue
            print(f"{name:>15} {len(lattice.edges):>6} {len(bars.edges):>5} {m:>6} {occt:>8.1f} {cpu:>6.1f} "
                  f"{man:>10.2f} {occt / man:>6.1f} {100 * (r.volume_mm3 / mesh.volume - 1):>10.3f} {r.solids:>6} "
                  f"{r.valid}  [{r.method}; runs {runs}{_route(r.route)}]", flush=True)


def _route(route: dict) -> str:
    """The hubs route's counts (where its time goes: clusters need OCCT's fuse), empty for the tree."""
    if "clusters" not in route:
        return ""
    return (f"; one-node hubs built directly {route['direct_hubs']}, nodes in clusters {route['cluster_nodes']}, "
            f"largest cluster {route['largest_cluster']}, clusters as split hub faces {route['union_clusters']}; "
            + ", ".join(f"{k} {route[k]}" for k in ("plan_s", "hubs_s", "sew_s") if k in route))


if __name__ == "__main__":
    main()
