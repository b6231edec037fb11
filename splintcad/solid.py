"""The B-rep builder: a lattice becomes one CAD solid (bars fused with node spheres).

Every edge becomes a cylinder (a *bar*) between its two nodes, every node a
sphere; the union of all of them is the splint. Routes:

* :func:`build_solid` - an OCCT B-rep (build123d ``Part``) for STEP export and
  exact volume, built one of two ways (``method``; ``"auto"`` tries them in
  this order):

  - **node hubs** (:mod:`splintcad.hubs`): every bar cut where its cross-section
    is clear of everything else (by a tilted plane where no perpendicular
    one is); each node's sphere with its bar pieces is a
    *hub*, and the hubs are sewn along the cut circles: no boolean between
    hubs. A hub of one node with equal bars is built face by face from its
    closed-form intersection curves (:mod:`splintcad.hub_faces`, about 10 ms, no
    boolean at all); nodes too close to be kept apart form a cluster, whose
    hubs are built the same way (each bar inside it carried whole by one end)
    and then split where they cross by OCCT's general fuse
    (:mod:`splintcad.cluster_union`), in worker processes. On the lattice our
    optimiser makes of the paper's draft the hubs take 3.3-3.5 s against the
    tree's 47 s (1.7-1.9x a manifold3d union of the same bars), on the draft
    itself 5.3-5.7 s (2.4-2.9x) against 47 s, and on our faithful-optimised
    wrist lattice 4.1-4.4 s (2.0-2.2x), where all three tree attempts broke
    (7 to 14 solids). Should the directly built hubs fail the final checks,
    every hub is fused instead.
  - **bisection tree**: the primitives sorted by spatial bisection into small
    leaves (``leaf_size`` primitives), each leaf fused in a worker process,
    the results fused pairwise up the tree, each level's merges again spread
    over the worker processes. OCCT's boolean cost grows faster than linearly
    with the number of shapes in one fuse, and one fuse of a whole lattice is
    slow and comes out broken, hence the tree.

  Shapes cross process boundaries as BRep text; the order of work is fixed, so
  the same lattice gives the same solid.
* :func:`mesh_union` - a manifold3d triangle-mesh union of the same bars. It is
  the **preview fast path** (seconds, mesh only, no CAD solid) and the
  independent check every OCCT fuse result is compared against.

Node radius. With spheres exactly as wide as the bars (the paper's choice) each
cylinder is tangent to its end spheres along a circle: the worst case for OCCT
booleans (issue 4: broken solids, fused groups that fail or lose 11 % of their
volume). A node sphere 1.25 x the bar radius (``DEFAULT_NODE_RADIUS_FACTOR``,
also ``DesignParams.node_radius_factor``) cuts every bar transversally 0.75 r
from the node centre, keeps the bar's end disk inside the sphere, and sits in
the middle of the 1.1-1.5 x range that fused valid; 1.15 x fused "valid" but
3 % short of the mesh union in the issue's measurement, too close to tangency.
Larger spheres add material and close small holes, so we stay at 1.25 x.
Each bar's ends stop inside its node spheres, short of the centres
(:func:`_bar_segments`), and each sphere has one pole inside a bar's hole, the
other pole and the seam away from the bars' intersection circles
(:func:`_sphere_frames`); the union is the same, but OCCT no longer meets
coincident end disks of bars running straight through a node, nor a bar's
intersection circle lying along a sphere's seam, and the STEP file reads back
with the same volume.
Ratios below 1.05 are refused (:class:`ValueError`).

Lattice clean-up (:func:`prepare_bars`): nodes closer than ``merge_tol_mm`` and
the two ends of every edge shorter than ``min_edge_mm`` (default: one bar
diameter) are merged into their mean position; bars that become loops or
duplicates are dropped. All of it is reported in :class:`BarSet`.

All lengths are mm, volumes mm^3.
"""

from __future__ import annotations

import io
import multiprocessing
import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from OCP.BRep import BRep_Builder
from OCP.BRepAlgoAPI import BRepAlgoAPI_Fuse
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepGProp import BRepGProp
from OCP.BRepPrimAPI import BRepPrimAPI_MakeCylinder, BRepPrimAPI_MakeSphere
from OCP.BRepTools import BRepTools
from OCP.gp import gp_Ax2, gp_Dir, gp_Pnt
from OCP.GProp import GProp_GProps
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_SOLID, TopAbs_WIRE
from OCP.TopExp import TopExp_Explorer
from OCP.TopoDS import TopoDS, TopoDS_Compound, TopoDS_Shape
from OCP.TopTools import TopTools_ListOfShape
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .errors import StageError
from .lattice import Lattice

DEFAULT_NODE_RADIUS_FACTOR = 1.25
"""Node sphere radius / bar radius when none is given (see the module docstring)."""

MIN_NODE_RADIUS_FACTOR = 1.05
"""Below this the sphere is nearly tangent to its bars; refused."""

BAR_END_TRIM = 0.5
"""Each bar end stops this fraction of the way from the node centre to where the
bar's end disk would touch the node sphere (see :func:`_bar_segments`)."""

VOLUME_TOLERANCE = 0.002
"""Largest accepted relative volume difference between a fuse and the mesh union (0.2 %).

The issue asked for 1 %, but OCCT fuses that come out valid yet short lose
less than that: a jittered 5 mm lattice's batched fuse was 0.22 % short (its
one-at-a-time fuse exact), and passed at 1 %. The check itself is good to far
better: the 12-segment mesh union (``CHECK_SEGMENTS``) is within 0.03 % of a
96-segment one on such a lattice and 0.012 % on the wrist lattices, and the
B-rep volumes are integrated to a bound of 1e-3 (measured within 5e-8)."""

MESH_SEGMENTS = 24
"""Circle segments of the mesh union's cylinders and spheres (radii are
volume-corrected, so 24 agree with 32 to 0.01 % on the wrist lattice; 64 costs 3-4 x the time of 32)."""

CHECK_SEGMENTS = 12
"""Circle segments of the mesh unions that check the B-rep. The check needs 0.2 %
(``VOLUME_TOLERANCE``). Against 96 segments: 12 are 0.012 % large on the wrist
lattices and 0.029 % on a jittered 5 mm lattice (16: 0.007 and 0.023 %); the
union of the faithful-optimised wrist lattice takes 0.71 s instead of 1.04 s
(on both cores; manifold3d is threaded)."""


# --------------------------------------------------------------------------
# the bars: a cleaned, per-primitive description of the lattice
# --------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BarSet:
    """The primitives of a lattice after clean-up. Lengths in mm.

    Attributes:
        nodes: (n, 3) node centres (merged nodes at their mean position).
        edges: (k, 2) node indices of every bar, each sorted, unique.
        bar_radius: (k,) radius of every bar.
        node_radius: (n,) radius of every node sphere.
        node_source: (n,) tuple per node of the lattice vertex indices merged into it.
        merged_groups: the lattice vertex-index groups (>= 2 vertices) that were merged.
        short_edges: (s, 2) lattice edges shorter than ``min_edge_mm`` that were collapsed.
        dropped_edges: number of lattice edges that vanished (collapsed or duplicates).
        dropped_nodes: lattice vertices on no edge (no sphere is made for them).
    """

    nodes: np.ndarray
    edges: np.ndarray
    bar_radius: np.ndarray
    node_radius: np.ndarray
    node_source: tuple[tuple[int, ...], ...] = field(repr=False)
    merged_groups: tuple[tuple[int, ...], ...] = ()
    short_edges: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    dropped_edges: int = 0
    dropped_nodes: tuple[int, ...] = ()

    @property
    def n_primitives(self) -> int:
        return len(self.edges) + len(self.nodes)

    def components(self) -> int:
        """Number of connected components of the bar graph (= expected solids)."""
        n = len(self.nodes)
        g = coo_matrix((np.ones(len(self.edges)), (self.edges[:, 0], self.edges[:, 1])), shape=(n, n))
        return int(connected_components(g, directed=False)[0])

    def summary(self) -> dict:
        """What clean-up changed, JSON-ready."""
        return {
            "nodes": int(len(self.nodes)),
            "bars": int(len(self.edges)),
            "merged_node_groups": [list(g) for g in self.merged_groups],
            "collapsed_short_edges": self.short_edges.tolist(),
            "dropped_edges": int(self.dropped_edges),
            "dropped_nodes": list(self.dropped_nodes),
        }


def _per_item(value: float | np.ndarray | None, default: float | np.ndarray, n: int, what: str) -> np.ndarray:
    """Broadcast a scalar or per-item radius to an (n,) float array (mm)."""
    arr = np.broadcast_to(np.asarray(default if value is None else value, dtype=np.float64), (n,)).copy()
    if not np.all(arr > 0):
        raise ValueError(f"{what} must be > 0")
    return arr


def prepare_bars(
    lattice: Lattice,
    bar_radius_mm: float | np.ndarray | None = None,
    node_radius_mm: float | np.ndarray | None = None,
    *,
    min_edge_mm: float | None = None,
    merge_tol_mm: float | None = None,
) -> BarSet:
    """Clean a lattice into bars and node spheres.

    Args:
        lattice: the lattice (edges in ``lattice.edges`` order).
        bar_radius_mm: scalar or (k,) per ``lattice.edges``; default ``lattice.bar_radius_mm``.
        node_radius_mm: scalar or (n,) per lattice vertex; default
            ``DEFAULT_NODE_RADIUS_FACTOR`` x the largest incident bar radius.
        min_edge_mm: edges shorter than this are collapsed; default one bar
            diameter (2 x the smallest bar radius at the edge).
        merge_tol_mm: nodes closer than this are merged; default 0.05 x the bar radius.

    Merged nodes take the mean position, the largest node radius of the group;
    duplicate bars keep the largest radius. Raises ``ValueError`` when a node
    sphere is not at least ``MIN_NODE_RADIUS_FACTOR`` x its thickest bar.
    """
    v0, e0 = lattice.vertices, lattice.edges
    n0, k0 = len(v0), len(e0)
    rb0 = _per_item(bar_radius_mm, lattice.bar_radius_mm, k0, "bar_radius_mm")
    # Largest bar radius at every vertex (0 for a vertex on no edge).
    vmax0 = np.zeros(n0)
    np.maximum.at(vmax0, e0.ravel(), np.repeat(rb0, 2))
    rn0 = _per_item(node_radius_mm, DEFAULT_NODE_RADIUS_FACTOR * np.where(vmax0 > 0, vmax0, rb0.max()),
                    n0, "node_radius_mm")
    min_edge = 2.0 * rb0 if min_edge_mm is None else np.full(k0, float(min_edge_mm))
    tol = 0.05 * float(rb0.min()) if merge_tol_mm is None else float(merge_tol_mm)

    # Union-find by connected components of "must merge" pairs; repeated because a
    # merged node sits at the group mean and may come closer to another node.
    label = np.arange(n0)
    pos = v0.copy()
    short_mask = np.zeros(k0, bool)
    for _ in range(10):
        grp_pos = np.zeros((label.max() + 1, 3))
        np.add.at(grp_pos, label, v0)
        grp_pos /= np.bincount(label)[:, None]
        pos = grp_pos[label]
        lengths = np.linalg.norm(pos[e0[:, 1]] - pos[e0[:, 0]], axis=1)
        new_short = (lengths < min_edge) & (label[e0[:, 0]] != label[e0[:, 1]])
        close = cKDTree(grp_pos).query_pairs(tol, output_type="ndarray") if tol > 0 else np.zeros((0, 2), int)
        if not new_short.any() and len(close) == 0:
            break
        short_mask |= new_short
        ng = len(grp_pos)
        pairs = np.vstack([label[e0[new_short]], close.reshape(-1, 2)])
        g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(ng, ng))
        _, sub = connected_components(g, directed=False)
        label = sub[label]
    else:
        raise StageError("lattice clean-up did not converge (merging short edges keeps creating new ones)")

    # Compact: keep only groups that are the end of a surviving edge.
    e = np.sort(label[e0], axis=1)
    keep = e[:, 0] != e[:, 1]
    used = np.unique(e[keep])
    remap = np.full(label.max() + 1, -1, np.int64)
    remap[used] = np.arange(len(used))
    e = remap[e[keep]]
    rb = rb0[keep]
    # Duplicate bars (two triangles collapsed onto one edge): keep the thickest.
    e_u, inv = np.unique(e, axis=0, return_inverse=True)
    rb_u = np.zeros(len(e_u))
    np.maximum.at(rb_u, inv.ravel(), rb)
    node_of_vertex = remap[label]
    nodes = np.zeros((len(used), 3))
    cnt = np.zeros(len(used))
    has = node_of_vertex >= 0
    np.add.at(nodes, node_of_vertex[has], v0[has])
    np.add.at(cnt, node_of_vertex[has], 1)
    nodes /= cnt[:, None]
    rn = np.zeros(len(used))
    np.maximum.at(rn, node_of_vertex[has], rn0[has])
    # The sphere must clearly exceed every bar at it, else bar and sphere are
    # (nearly) tangent and OCCT's fuse breaks.
    bar_at_node = np.zeros(len(used))
    np.maximum.at(bar_at_node, e_u.ravel(), np.repeat(rb_u, 2))
    bad = rn < MIN_NODE_RADIUS_FACTOR * bar_at_node
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"node radius {rn[i]:.3f} mm is below {MIN_NODE_RADIUS_FACTOR} x its bar radius "
                         f"{bar_at_node[i]:.3f} mm: sphere and bar would be nearly tangent, which OCCT "
                         f"cannot fuse reliably; use >= {DEFAULT_NODE_RADIUS_FACTOR} x")

    order = np.argsort(node_of_vertex, kind="stable")
    src = np.split(order[has[order]], np.cumsum(cnt.astype(int))[:-1])
    node_source = tuple(tuple(int(i) for i in s) for s in src)
    return BarSet(
        nodes=nodes,
        edges=e_u,
        bar_radius=rb_u,
        node_radius=rn,
        node_source=node_source,
        merged_groups=tuple(s for s in node_source if len(s) > 1),
        short_edges=e0[short_mask],
        dropped_edges=int(k0 - len(e_u)),
        dropped_nodes=tuple(int(i) for i in np.nonzero(~has)[0]),
    )


def _bar_segments(bars: BarSet, idx_edges: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(start points, unit directions, lengths) of the chosen bars' cylinders.

    A bar does not run from node centre to node centre: each end is pulled back
    by ``BAR_END_TRIM`` x sqrt(R^2 - r^2) (R the node sphere's radius, r the
    bar's), which keeps its end disk strictly inside the node sphere (its rim
    at sqrt(t^2 + r^2) < R), so the union with the spheres is exactly the same
    solid. Centre-to-centre bars put the end disks of all bars at a node
    through one point, the node centre; two bars running straight through a
    node (nearly collinear, common in near-equilateral lattices) then have
    nearly coincident end disks, and OCCT's fuse of those with a third bar
    silently lost 30 % of a leaf's volume. Both the B-rep and the mesh check
    use these segments.
    """
    e = bars.edges[idx_edges]
    p, q = bars.nodes[e[:, 0]], bars.nodes[e[:, 1]]
    d = q - p
    full = np.linalg.norm(d, axis=1)
    d = d / full[:, None]
    t0, t1 = bar_trims(bars, idx_edges)
    return p + t0[:, None] * d, d, full - t0 - t1


def bar_trims(bars: BarSet, idx_edges: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distances (mm) from the chosen bars' first and second node centres to where
    their cylinders start: ``BAR_END_TRIM * sqrt(R^2 - r^2)`` (see :func:`_bar_segments`)."""
    idx = np.arange(len(bars.edges)) if idx_edges is None else idx_edges
    e, rb = bars.edges[idx], bars.bar_radius[idx]
    t0, t1 = (BAR_END_TRIM * np.sqrt(np.maximum(bars.node_radius[e[:, i]] ** 2 - rb ** 2, 0.0)) for i in (0, 1))
    return t0, t1


# --------------------------------------------------------------------------
# mesh union (manifold3d): preview fast path and independent check
# --------------------------------------------------------------------------
def _rotations_z_to(d: np.ndarray) -> np.ndarray:
    """(k, 3, 3) rotations taking +z onto the unit vectors ``d`` (Rodrigues, vectorised)."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d)
    s = np.linalg.norm(axis, axis=1)
    c = d[:, 2]
    k = np.where(s[:, None] > 1e-12, axis / np.maximum(s, 1e-300)[:, None], np.array([1.0, 0.0, 0.0]))
    kx = np.zeros((len(d), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx -= kx.transpose(0, 2, 1)
    # For d = -z (s = 0, c = -1) this gives a half turn about x, as wanted.
    return np.eye(3) + s[:, None, None] * kx + (1 - c)[:, None, None] * (kx @ kx)


def _manifolds(bars: BarSet, idx_edges: np.ndarray, idx_nodes: np.ndarray, segments: int) -> list:
    """manifold3d primitives for the chosen bars (trimmed, see :func:`_bar_segments`) and nodes."""
    a, d, length = _bar_segments(bars, idx_edges)
    return _mesh_primitives(a, d, length, bars.bar_radius[idx_edges], bars.nodes[idx_nodes],
                            bars.node_radius[idx_nodes], segments)


def _mesh_primitives(a: np.ndarray, d: np.ndarray, length: np.ndarray, radius: np.ndarray,
                     centres: np.ndarray, node_radius: np.ndarray, segments: int) -> list:
    """manifold3d cylinders (start ``a``, unit direction ``d``, ``length``) and spheres, sized to the exact volumes.

    A polygon inscribed in a circle has less area than the circle; the bars'
    radii are scaled so the prism's cross-section equals pi r^2, and the spheres
    so their mesh volume equals 4/3 pi R^3. Then the mesh union's volume is an
    unbiased estimate of the B-rep volume, not 0.2-0.5 % short of it.
    """
    import manifold3d as m3

    rot = _rotations_z_to(d)
    area_fix = np.sqrt(2 * np.pi / (segments * np.sin(2 * np.pi / segments)))
    unit_sphere = m3.Manifold.sphere(1.0, segments)
    sphere_fix = (4.0 / 3.0 * np.pi / unit_sphere.volume()) ** (1.0 / 3.0)
    out = []
    for i, (l, r) in enumerate(zip(length.tolist(), radius.tolist())):
        cyl = m3.Manifold.cylinder(l, r * area_fix, -1.0, segments)
        out.append(cyl.transform(np.hstack([rot[i], a[i][:, None]])))
    for c, r in zip(centres.tolist(), node_radius.tolist()):
        out.append(unit_sphere.scale([r * sphere_fix] * 3).translate(c))
    return out


def mesh_of_segments(a: np.ndarray, b: np.ndarray, radius: np.ndarray, centres: np.ndarray,
                     node_radius: np.ndarray, segments: int = MESH_SEGMENTS, trims: Sequence = ()):
    """manifold3d union of cylinders from ``a`` to ``b`` (radius per row) and spheres (mm).

    ``trims``: per cylinder None or a plane (unit normal, offset) that cuts it,
    keeping the side the normal points to (a bar piece with a tilted cut)."""
    import manifold3d as m3

    d = b - a
    length = np.linalg.norm(d, axis=1)
    prims = _mesh_primitives(a, d / length[:, None], length, radius, centres, node_radius, segments)
    for n, trim in enumerate(trims):
        if trim is not None:
            prims[n] = prims[n].trim_by_plane(tuple(trim[0].tolist()), trim[1])
    return m3.Manifold.batch_boolean(prims, m3.OpType.Add)


def _mesh_union_manifold(bars: BarSet, idx_edges: np.ndarray | None = None, idx_nodes: np.ndarray | None = None,
                         segments: int = MESH_SEGMENTS):
    import manifold3d as m3

    ie = np.arange(len(bars.edges)) if idx_edges is None else np.asarray(idx_edges)
    inn = np.arange(len(bars.nodes)) if idx_nodes is None else np.asarray(idx_nodes)
    return m3.Manifold.batch_boolean(_manifolds(bars, ie, inn, segments), m3.OpType.Add)


def mesh_union(
    lattice: Lattice | BarSet,
    bar_radius_mm: float | np.ndarray | None = None,
    node_radius_mm: float | np.ndarray | None = None,
    *,
    segments: int = MESH_SEGMENTS,
    **clean_kw,
):
    """The union of the bars and node spheres as a closed triangle mesh (trimesh).

    The preview fast path: a manifold3d ``batch_boolean``, seconds for a
    paper-sized lattice, but a mesh only (no STEP). Also the independent check
    of :func:`build_solid`. A :class:`Lattice` is cleaned with
    :func:`prepare_bars` (same arguments) first; a :class:`BarSet` is used as is.
    ``segments`` is the number of segments per circle; radii are scaled so the
    volume is unbiased (see :func:`_manifolds`).
    """
    import trimesh

    bars = lattice if isinstance(lattice, BarSet) else prepare_bars(lattice, bar_radius_mm, node_radius_mm, **clean_kw)
    mesh = _mesh_union_manifold(bars, segments=segments).to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts), process=False)


# --------------------------------------------------------------------------
# OCCT helpers (run in worker processes too: keep them module-level)
# --------------------------------------------------------------------------
def _to_brep(shape: TopoDS_Shape) -> bytes:
    """BRep text of a shape. (OCCT's binary format failed to read back through
    Python streams for larger shapes in our tests, so text it is.)"""
    buf = io.BytesIO()
    BRepTools.Write_s(shape, buf)
    return buf.getvalue()


def _from_brep(data: bytes) -> TopoDS_Shape:
    shape = TopoDS_Shape()
    BRepTools.Read_s(shape, io.BytesIO(data), BRep_Builder())
    return shape


_DOWNCAST = {TopAbs_SOLID: TopoDS.Solid_s, TopAbs_SHELL: TopoDS.Shell_s, TopAbs_FACE: TopoDS.Face_s,
             TopAbs_WIRE: TopoDS.Wire_s, TopAbs_EDGE: TopoDS.Edge_s}


def compound(shapes) -> TopoDS_Compound:
    """An OCCT compound of the shapes, in their order."""
    comp, builder = TopoDS_Compound(), BRep_Builder()
    builder.MakeCompound(comp)
    for s in shapes:
        builder.Add(comp, s)
    return comp


def subshapes(shape: TopoDS_Shape, kind) -> list:
    """The sub-shapes of one kind (``TopAbs_SOLID``, ``_SHELL``, ``_FACE``, ``_WIRE`` or ``_EDGE``),
    downcast, in OCCT's (deterministic) traversal order."""
    cast = _DOWNCAST[kind]
    ex, out = TopExp_Explorer(shape, kind), []
    while ex.More():
        out.append(cast(ex.Current()))
        ex.Next()
    return out


def solids_of(shape: TopoDS_Shape) -> list[TopoDS_Shape]:
    """The solids of a shape, in OCCT's (deterministic) traversal order."""
    return subshapes(shape, TopAbs_SOLID)


def volume_and_centre(shape: TopoDS_Shape, rel_error: float | None = None) -> tuple[float, np.ndarray]:
    """Volume (mm^3) and centre of mass (mm) of a shape.

    ``rel_error``: integrate adaptively to that relative error instead of by
    OCCT's fixed Gauss rule; 1e-3 halves the time on a hub-built lattice
    (degree-8 pcurves) and still came out within 5e-8 of it.
    """
    props = GProp_GProps()
    if rel_error is None:
        BRepGProp.VolumeProperties_s(shape, props)
    else:
        BRepGProp.VolumeProperties_s(shape, props, rel_error)
    c = props.CentreOfMass()
    return props.Mass(), np.array([c.X(), c.Y(), c.Z()])


def is_valid(shape: TopoDS_Shape) -> bool:
    """OCCT's BRepCheck verdict on a shape (checked in parallel threads: 0.72 -> 0.48 s on 2 cores)."""
    return bool(BRepCheck_Analyzer(shape, True, True).IsValid())


def _make_primitives(bars: BarSet, idx_edges: np.ndarray, idx_nodes: np.ndarray) -> list[TopoDS_Shape]:
    """OCCT cylinders (trimmed ends, see :func:`_bar_segments`) and spheres; one call each."""
    a, d, length = _bar_segments(bars, idx_edges)
    out = [BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(*p), gp_Dir(*u)), float(bars.bar_radius[k]), float(l)).Shape()
           for p, u, l, k in zip(a.tolist(), d.tolist(), length, idx_edges)]
    frames = _sphere_frames(bars)
    out += [BRepPrimAPI_MakeSphere(gp_Ax2(gp_Pnt(*bars.nodes[j].tolist()), gp_Dir(*frames[j, 0].tolist()),
                                          gp_Dir(*frames[j, 1].tolist())), float(bars.node_radius[j])).Shape()
            for j in idx_nodes]
    return out


def _sphere_frames(bars: BarSet) -> np.ndarray:
    """(n, 2, 3) pole axis and seam direction of every node sphere.

    OCCT's sphere has poles on its axis and a seam half-plane (spanned by the
    axis and the X direction). Two constraints:

    * fuse: with the default frame (+z, +x) a bar of the wrist draft lattice
      whose intersection circle with its node sphere fell near the seam did
      not fuse with it at all (two solids); a pole axis along the bar
      nearest the direction farthest from all bars (blind to where the
      opposite pole falls) broke the wrist draft into 13 solids;
    * STEP: with the pole axis farthest from every bar (the previous rule)
      the STEP reader rebuilt three sphere faces of a 17-node lattice with the
      wrong region (-8 % volume on reading back; the default frame read back
      exactly). The mechanism is not pinned down; the rule below reads back
      exactly on the test lattices and the wrist draft.

    So one pole is the outward direction of a bar at the node, deep inside
    that bar's hole in the sphere; of the bars, the one whose opposite pole
    lies farthest (in angle) from every bar's intersection circle (angular
    radius asin(r / R) around the bar) is taken. The seam's azimuth is the one
    farthest from the other bars' azimuths (both ways).
    """
    n = len(bars.nodes)
    az = np.linspace(0.0, 2 * np.pi, 72, endpoint=False)
    frames = np.zeros((n, 2, 3))
    inc: list[list[int]] = [[] for _ in range(n)]
    for k, (i, j) in enumerate(bars.edges.tolist()):
        inc[i].append(k)
        inc[j].append(k)
    for v in range(n):
        ks = np.asarray(inc[v])
        other = np.where(bars.edges[ks, 0] == v, bars.edges[ks, 1], bars.edges[ks, 0])
        u = bars.nodes[other] - bars.nodes[v]
        u /= np.linalg.norm(u, axis=1)[:, None]  # outward bar directions
        alpha = np.arcsin(np.clip(bars.bar_radius[ks] / bars.node_radius[v], 0.0, 1.0))
        # clearance[i]: angle from the pole -u[i] to the nearest intersection circle.
        clearance = np.abs(np.arccos(np.clip(-u @ u.T, -1.0, 1.0)) - alpha[None, :]).min(axis=1)
        z = u[int(np.argmax(clearance))]
        # An in-plane basis, then the seam azimuth farthest from the bars' azimuths
        # (bars along the pole axis have none).
        a = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(z, a)
        side = u[np.abs(u @ z) < 0.999]
        phi = 0.0
        if len(side):
            psi = np.arctan2(side @ b, side @ a)
            psi = np.concatenate([psi, psi + np.pi])
            gap = np.abs((az[:, None] - psi[None, :] + np.pi) % (2 * np.pi) - np.pi).min(axis=1)
            phi = az[int(np.argmax(gap))]
        frames[v, 0] = z
        frames[v, 1] = np.cos(phi) * a + np.sin(phi) * b
    return frames


def _fuse(shapes: Sequence[TopoDS_Shape], fuzzy: float = 0.0, parallel: bool = False) -> TopoDS_Shape:
    """One batched ``BRepAlgoAPI_Fuse`` of all shapes; raises on an OCCT error."""
    if len(shapes) == 1:
        return shapes[0]
    args, tools = TopTools_ListOfShape(), TopTools_ListOfShape()
    args.Append(shapes[0])
    for s in shapes[1:]:
        tools.Append(s)
    op = BRepAlgoAPI_Fuse()
    op.SetArguments(args)
    op.SetTools(tools)
    op.SetRunParallel(parallel)
    if fuzzy > 0:
        op.SetFuzzyValue(fuzzy)
    op.Build()
    if not op.IsDone():  # false whenever the algorithm reported an error
        raise StageError("BRepAlgoAPI_Fuse failed")
    return op.Shape()


@dataclass(frozen=True)
class _Job:
    """A fuse task for a worker: either a leaf (primitive indices) or a merge (two BRep strings)."""

    idx_edges: np.ndarray
    idx_nodes: np.ndarray
    parts: tuple[bytes, ...] = ()
    fuzzy: float = 0.0
    parallel: bool = False


_BARS: BarSet | None = None  # the bars, installed once per worker process


def _init_worker(bars: BarSet) -> None:
    global _BARS
    _BARS = bars


def _check_against_mesh(shape: TopoDS_Shape, bars: BarSet, idx_edges: np.ndarray, idx_nodes: np.ndarray,
                        tol: float, segments: int = CHECK_SEGMENTS) -> tuple[float, float, int]:
    """Solid count and volume of a fuse result against the mesh union of the same primitives.

    Returns (B-rep volume, mesh volume, solids); raises :class:`StageError` on a mismatch.
    """
    mesh = _mesh_union_manifold(bars, idx_edges, idx_nodes, segments)
    want_solids = len(mesh.decompose())
    mv = mesh.volume()
    vol = volume_and_centre(shape)[0]
    solids = len(solids_of(shape))
    if solids != want_solids:
        raise StageError(f"fuse gave {solids} solids, the mesh union {want_solids}")
    if abs(vol - mv) > tol * mv:
        raise StageError(f"fuse volume {vol:.1f} mm3 differs from the mesh union's {mv:.1f} mm3 "
                         f"by {100 * (vol / mv - 1):+.2f} %")
    return vol, mv, solids


def _run_job(job: _Job) -> tuple[bytes, float, float]:
    """Worker: fuse one leaf or merge and check it; return (BRep text, volume mm^3, seconds).

    A leaf is checked against the mesh union of its own primitives (solid count
    and volume; a few ms). A merge must be done and must not have more solids
    than its parts. Its volume is not computed: GProp takes 1.8 s on the whole
    wrist solid, 12 s summed over the tree, and a merge that lost material
    shows in the final solid's volume, which is compared with the mesh union
    of everything (volumes only add up the tree).
    """
    t0 = time.perf_counter()
    bars = _BARS
    assert bars is not None
    if job.parts:
        shapes = [_from_brep(p) for p in job.parts]
        shape = _fuse(shapes, job.fuzzy, job.parallel)
        vol = float("nan")
        if len(solids_of(shape)) > sum(len(solids_of(p)) for p in shapes):
            raise StageError("merge produced more solids than its parts")
    else:
        shape = _fuse(_make_primitives(bars, job.idx_edges, job.idx_nodes), job.fuzzy, job.parallel)
        vol, _, _ = _check_against_mesh(shape, bars, job.idx_edges, job.idx_nodes, VOLUME_TOLERANCE)
    return _to_brep(shape), vol, time.perf_counter() - t0


# --------------------------------------------------------------------------
# the builder
# --------------------------------------------------------------------------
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


def _bisection_order(centres: np.ndarray, leaf_size: int) -> list[np.ndarray]:
    """Split item indices by recursive median bisection along the widest axis.

    Returns the leaves left to right, so neighbouring leaves are spatial
    neighbours and the pairwise merge tree fuses shapes that touch.
    """
    leaves: list[np.ndarray] = []

    def split(idx: np.ndarray) -> None:
        if len(idx) <= leaf_size:
            leaves.append(idx)
            return
        p = centres[idx]
        axis = int(np.argmax(np.ptp(p, axis=0)))
        idx = idx[np.argsort(p[:, axis], kind="stable")]
        half = len(idx) // 2
        split(idx[:half])
        split(idx[half:])

    split(np.arange(len(centres)))
    return leaves


def worker_pool(bars: BarSet, workers: int) -> ProcessPoolExecutor | None:
    """A pool of ``workers`` processes that know the bars (None for 1: run here); this process knows them too."""
    _init_worker(bars)  # the parent runs the last merges / the sewing itself
    if workers <= 1:
        return None
    # fork: workers inherit the bars and the imports (spawn would re-import
    # OCP per worker, ~1-2 s, and re-run an unguarded __main__). The pool is
    # made before this process runs any threaded OCCT code.
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    return ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(bars,))


def mesh_union_volume() -> tuple[float, int]:
    """(volume mm^3, connected components) of the mesh union of all the worker's bars."""
    assert _BARS is not None
    mesh = _mesh_union_manifold(_BARS, segments=CHECK_SEGMENTS)
    return mesh.volume(), len(mesh.decompose())


def _fuse_tree(bars: BarSet, leaf_size: int, workers: int,
               fuzzy: float) -> tuple[TopoDS_Shape, tuple[float, int], dict]:
    """Fuse leaves of the bisection, then merge pairwise level by level.

    Returns the shape, the (volume, components) of the mesh union of all bars
    for the final check, and per-level timings.
    """
    ne = len(bars.edges)
    centres = np.vstack([bars.nodes[bars.edges].mean(axis=1), bars.nodes])
    leaves = _bisection_order(centres, leaf_size)
    # Per leaf: (edge indices, node indices); merges concatenate them.
    groups = [(np.sort(g[g < ne]), np.sort(g[g >= ne] - ne)) for g in leaves]
    jobs = [_Job(ie, inn, fuzzy=fuzzy) for ie, inn in groups]
    timing = {"leaves": len(jobs), "levels": []}

    def run(pool, batch: list[_Job]) -> list[tuple[bytes, float, float]]:
        t = time.perf_counter()
        if pool is None or len(batch) == 1:
            out = [_run_job(j) for j in batch]
        else:
            out = list(pool.map(_run_job, batch))  # map keeps the order: deterministic
        timing["levels"].append((len(batch), round(time.perf_counter() - t, 2),
                                 round(sum(o[2] for o in out), 2)))
        return out

    mesh_future = None
    pool = worker_pool(bars, workers if len(jobs) > 1 else 1)
    try:
        breps = run(pool, jobs)
        while len(breps) > 1:
            merged_jobs, nxt_groups = [], []
            for i in range(0, len(breps) - 1, 2):
                ie = np.concatenate([groups[i][0], groups[i + 1][0]])
                inn = np.concatenate([groups[i][1], groups[i + 1][1]])
                merged_jobs.append(_Job(ie, inn, (breps[i][0], breps[i + 1][0]), fuzzy,
                                        parallel=len(breps) <= 3))
                nxt_groups.append((ie, inn))
            if len(merged_jobs) == 1 and pool is not None and mesh_future is None:
                # From here on one merge per level runs in this process: let an
                # idle worker compute the final check's mesh union meanwhile.
                mesh_future = pool.submit(mesh_union_volume)
            tail = [breps[-1]] if len(breps) % 2 else []
            if tail:
                nxt_groups.append(groups[-1])
            breps = run(pool, merged_jobs) + tail
            groups = nxt_groups
        mesh = mesh_future.result() if mesh_future is not None else mesh_union_volume()
    finally:
        if pool is not None:
            pool.shutdown()
    return _from_brep(breps[0][0]), mesh, timing


METHODS = ("auto", "hubs", "tree")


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
        method: ``"hubs"`` (node hubs sewn, :mod:`splintcad.hubs`: one-node hubs
            built directly, or failing that all fused), ``"tree"`` (bisection tree
            of fuses) or ``"auto"``: hubs, and the tree if those fail.
        leaf_size: primitives per leaf of the bisection tree.
        workers: worker processes; default ``min(2, os.cpu_count())``.
        min_edge_mm, merge_tol_mm: clean-up thresholds, see :func:`prepare_bars`.

    Every fuse (hub, leaf and merge) is checked against a manifold3d union of
    the same primitives (solid count, volume within 0.2 %); the final solid by
    ``BRepCheck_Analyzer``, its solid count and its volume against the mesh
    union of all bars. A failed attempt is retried the next way (tree: other
    leaf sizes, then a fuzzy value); if all fail a :class:`StageError` lists
    what went wrong.
    """
    from build123d import Part

    from .hubs import fuse_hubs

    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, not {method!r}")
    t0 = time.perf_counter()
    bars = lattice if isinstance(lattice, BarSet) else prepare_bars(
        lattice, bar_radius_mm, node_radius_mm, min_edge_mm=min_edge_mm, merge_tol_mm=merge_tol_mm)
    if len(bars.edges) == 0:
        raise StageError("the lattice has no bars left after clean-up")
    workers = min(2, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    want_solids = bars.components()
    strategies: list[tuple[str, int, float]] = []
    if method in ("auto", "hubs"):
        # One-node hubs built face by face, then (should that fail) every hub fused.
        strategies += [("direct hubs", 0, 0.0), ("hubs", 0, 0.0)]
    if method in ("auto", "tree"):
        strategies += [("tree", leaf_size, 0.0), ("tree", max(3, leaf_size // 2), 0.0), ("tree", leaf_size + 4, 1e-4)]
    failures: list[str] = []
    for how, leaf, fuzzy in strategies:
        if how.endswith("hubs"):
            label = f"node hubs{' (one-node hubs built directly)' if how == 'direct hubs' else ''} sewn, " \
                    f"workers={workers}"
        else:
            label = f"bisection-tree leaf={leaf} workers={workers}" + (f" fuzzy={fuzzy:g}" if fuzzy else "")
        try:
            if how.endswith("hubs"):
                shape, vol, (mv, mesh_parts), timing = fuse_hubs(bars, workers, direct=how == "direct hubs")
            else:
                shape, (mv, mesh_parts), timing = _fuse_tree(bars, leaf, workers, fuzzy)
                vol = volume_and_centre(shape)[0]
            if not is_valid(shape):
                raise StageError("BRepCheck_Analyzer: the fused solid is not valid")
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
        part = Part(shape)
        part.label = "splint"
        return SolidResult(part, vol, mv, solids, True, bars, time.perf_counter() - t0, label, tuple(failures),
                           timing)
    raise StageError("could not fuse the lattice into a valid solid:\n  " + "\n  ".join(failures))
