"""The B-rep builder: a lattice becomes one checked CAD solid (bars fused with node spheres).

Every edge becomes a cylinder (a *bar*) between its two nodes, every node a
sphere; the union of all of them is the splint. :func:`build_solid` builds it
as an OCCT B-rep (a build123d ``Part``, for STEP export and exact volume) by the
first way in :func:`strategies` that passes the checks:

* **node hubs** (:mod:`splintcad.brep.hubs`): every bar cut where its
  cross-section is clear of everything else, each node's sphere with its bar
  pieces a *hub*, built face by face from closed-form curves where it can
  (:mod:`splintcad.brep.hub_faces`), nodes too close to keep apart built
  together as clusters (:mod:`splintcad.brep.hub_cluster`), and all of it
  sewn along the cut curves: no boolean between hubs;
* **bisection tree** (:mod:`splintcad.brep.tree`): small leaves of primitives
  fused, then merged pairwise up the tree.

Every result is checked against :func:`splintcad.brep.mesh_check.mesh_union`,
a manifold3d union of the same bars (also the preview fast path): one solid per
mesh-union piece, volume within 0.2 %, and ``BRepCheck_Analyzer``. The work runs
in worker processes in a fixed order, so the same lattice gives the same solid.
``docs/brep.md`` has the glossary, the diagram and the fallback order.

Node spheres are 1.25 x the bar radius by default (``DEFAULT_NODE_RADIUS_FACTOR``
in :mod:`splintcad.brep.bars`): with equal radii every bar is tangent to its end
spheres, the worst case for OCCT booleans. All lengths are mm, volumes mm^3.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from build123d import Part

from ..errors import StageError
from ..lattice.lattice import Lattice
from .bars import BarSet, prepare_bars
from .hubs import HubsResult, fuse_hubs
from .mesh_check import VOLUME_TOLERANCE
from .occ import solids_of
from .tree import TreeResult, fuse_tree
from .workers import check_valid, default_workers


@dataclass(frozen=True, eq=False)
class SolidResult:
    """The fused splint and the facts about it.

    Attributes:
        part: build123d ``Part`` labelled ``"splint"``: one closed solid per
            connected component of the lattice.
        volume_mm3: B-rep volume.
        mesh_volume_mm3: volume of the independent manifold3d union it was checked against.
        solids: number of solids (= connected components).
        valid: BRepCheck_Analyzer verdict (always True: an invalid result raises).
        bars: the cleaned primitives (what was merged or dropped is in there).
        seconds: wall time of the build, checks included.
        method: how it was built, e.g. ``"bisection-tree leaf=8 workers=2"``.
        attempts: the failed attempts before the one that worked, with their errors.
        route: the route's own counts and times, e.g. for the hubs ``clusters``,
            ``cluster_nodes`` (nodes whose hubs are fused with others'),
            ``direct_hubs`` (one-node hubs built without a boolean), ``hubs_s``, ``sew_s``.
        face_volumes: what each face of ``part`` (OCCT's face order) adds to its volume (mm^3, from
            the origin: a directly built hub's faces in closed form, a fused cluster's integrated to
            1e-3 each, by the workers), when the route measured them; the split uses them for the
            faces it leaves as they are.
    """

    part: object
    volume_mm3: float
    mesh_volume_mm3: float
    solids: int
    valid: bool
    bars: BarSet
    seconds: float
    method: str
    attempts: tuple[str, ...] = ()
    route: dict = field(default_factory=dict)
    face_volumes: np.ndarray | None = field(default=None, repr=False)

    @property
    def volume_error(self) -> float:
        """Relative difference B-rep vs mesh-union volume."""
        return self.volume_mm3 / self.mesh_volume_mm3 - 1.0

    def summary(self) -> dict:
        """JSON-ready facts for report.json."""
        return {
            "volume_mm3": round(self.volume_mm3, 3),
            "mesh_union_volume_mm3": round(self.mesh_volume_mm3, 3),
            "volume_difference_percent": round(100 * self.volume_error, 3),
            "solids": self.solids,
            "valid": self.valid,
            "seconds": round(self.seconds, 2),
            "method": self.method,
            "failed_attempts": list(self.attempts),
            "route": dict(self.route),
            "cleanup": self.bars.summary(),
        }


METHODS = ("auto", "hubs", "tree")

Route = Callable[[BarSet], "HubsResult | TreeResult"]


def strategies(method: str, leaf_size: int, workers: int) -> list[tuple[str, Route]]:
    """The ways :func:`build_solid` tries, in order, each (label, route): for ``"hubs"`` the node
    hubs with one-node hubs built directly, then every hub fused; for ``"tree"`` the bisection tree
    at ``leaf_size``, at half of it, then a little larger with a fuzzy value; ``"auto"`` both."""
    out: list[tuple[str, Route]] = []
    if method in ("auto", "hubs"):
        out += [(f"node hubs (one-node hubs built directly) sewn, workers={workers}",
                 lambda bars: fuse_hubs(bars, workers, direct=True)),
                (f"node hubs sewn, workers={workers}", lambda bars: fuse_hubs(bars, workers, direct=False))]
    if method in ("auto", "tree"):
        for leaf, fuzzy in ((leaf_size, 0.0), (max(3, leaf_size // 2), 0.0), (leaf_size + 4, 1e-4)):
            out.append((f"bisection-tree leaf={leaf} workers={workers}" + (f" fuzzy={fuzzy:g}" if fuzzy else ""),
                        lambda bars, leaf=leaf, fuzzy=fuzzy: fuse_tree(bars, leaf, workers, fuzzy)))
    return out


def build_solid(
    lattice: Lattice | BarSet,
    bar_radius_mm: float | np.ndarray | None = None,
    node_radius_mm: float | np.ndarray | None = None,
    *,
    method: str = "auto",
    leaf_size: int = 8,
    workers: int | None = None,
    min_edge_mm: float | None = None,
    merge_tol_mm: float | None = None,
) -> SolidResult:
    """Fuse a cylinder per edge and a sphere per node into a checked CAD solid.

    Args:
        lattice: a :class:`Lattice` (cleaned by :func:`prepare_bars`) or a ready :class:`BarSet`.
        bar_radius_mm: scalar or per edge (``lattice.edges`` order); default the lattice's.
        node_radius_mm: scalar or per vertex; default 1.25 x the thickest bar at the node.
        method: ``"hubs"`` (node hubs sewn, :mod:`splintcad.brep.hubs`: one-node hubs
            built directly, or failing that all fused), ``"tree"`` (bisection tree
            of fuses) or ``"auto"``: hubs, and the tree if those fail.
        leaf_size: primitives per leaf of the bisection tree.
        workers: worker processes; default ``$SPLINTCAD_WORKERS`` or ``min(2, os.cpu_count())``
            (:func:`~splintcad.brep.workers.default_workers`).
        min_edge_mm, merge_tol_mm: clean-up thresholds, see :func:`prepare_bars`.

    Every fuse (hub, leaf and merge) is checked against a manifold3d union of
    the same primitives (solid count, volume within 0.2 %); the final solid by
    ``BRepCheck_Analyzer``, its solid count and its volume against the mesh
    union of all bars. A failed attempt is retried the next way (tree: other
    leaf sizes, then a fuzzy value); if all fail a :class:`StageError` lists
    what went wrong.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, not {method!r}")
    t0 = time.perf_counter()
    bars = lattice if isinstance(lattice, BarSet) else prepare_bars(
        lattice, bar_radius_mm, node_radius_mm, min_edge_mm=min_edge_mm, merge_tol_mm=merge_tol_mm)
    if len(bars.edges) == 0:
        raise StageError("the lattice has no bars left after clean-up")
    workers = default_workers() if workers is None else max(1, int(workers))
    want_solids = bars.components()
    failures: list[str] = []
    for label, route in strategies(method, leaf_size, workers):
        result = None
        try:
            result = route(bars)
            shape, vol = result.shape, result.volume_mm3
            checked = time.perf_counter()
            if not check_valid(shape, workers):
                raise StageError("BRepCheck_Analyzer: the fused solid is not valid")
            checked = round(time.perf_counter() - checked, 2)
            mv, mesh_parts = result.mesh_volume_mm3, result.mesh_pieces  # a worker may still be computing it
            solids = len(solids_of(shape))
            # Bars of non-adjacent nodes may overlap (thin triangles), so the
            # mesh union's pieces, not the graph's components, say how many
            # solids there must be.
            if solids != mesh_parts:
                raise StageError(f"{solids} solids, the mesh union has {mesh_parts} pieces "
                                 f"({want_solids} graph components)")
            if abs(vol - mv) > VOLUME_TOLERANCE * mv:
                raise StageError(f"volume {vol:.1f} mm3 differs from the mesh union's {mv:.1f} mm3 "
                                 f"by {100 * (vol / mv - 1):+.2f} %")
        except Exception as exc:  # OCCT raises Standard_Failure, workers may die: try the next way
            failures.append(f"{label}: {type(exc).__name__}: {exc}")
            continue
        finally:
            if result is not None:
                result.close()  # a mesh union still running is not wanted: its worker ends
        part = Part(shape)
        part.label = "splint"
        return SolidResult(part, vol, mv, solids, True, bars, time.perf_counter() - t0, label, tuple(failures),
                           {**result.timing, "check_s": checked}, getattr(result, "face_volumes", None))
    raise StageError("could not fuse the lattice into a valid solid:\n  " + "\n  ".join(failures))
