"""Stage 2: offset the skin outward by the bar radius (+ clearance).

Method: a distance-field offset. The unsigned distance to the skin is sampled
on a voxel grid and the iso-surface at the offset distance is extracted with
marching cubes (libigl). Unlike moving vertices along normals, the iso-surface
of a distance field cannot self-intersect, so concave places (the web between
thumb and palm, skin folds) come out as a clean rounded fill.

Narrow band. Only grid points near the iso-surface need the exact distance
(marching cubes interpolates along cell edges whose ends lie on both sides, and
both ends of such an edge are within one cell of the iso-surface). So:

1. the skin is sampled densely (every point of it within half a cell of a
   sample) and each sample marks its nearest grid point; a Euclidean distance
   transform of the marks (scipy) gives every grid point's distance to the
   skin within ``tol`` = half a cell + half a cell diagonal;
2. the points where that estimate is within one cell + ``tol`` of the offset get
   the exact point-to-triangle distance (libigl's AABB tree); elsewhere the
   estimate's side of the offset is already certain;
3. the outside of the offset is the region connected to the grid's border: the
   pockets deep inside a thick limb (where the unsigned distance exceeds the
   offset again) are filled, so there is no inner sheet, and tiny islands of
   the iso-level in the outside are dropped;
4. marching cubes on the cells whose corners lie on both sides.

The skin samples, the distance transform (two slabs of the grid) and the fold
test below run as two jobs side by side in threads (:mod:`splintcad.threads`):
C++ calls that release Python's lock; the mesh does not depend on the number
of threads.

Region crop. The region (planned before the offset) lies between two planes;
the skin farther than the offset + ``CROP_MARGIN_MM`` beyond them is left out
(:func:`crop_to_slab`), so a leg-and-foot scan with a sleeve on the shin needs a
field around the shin only. Inside the planes the result is the whole skin's offset.

Memory and time follow the number of grid cells: a scan whose bounding box
would need more than ``MAX_FIELD_CELLS`` at ``cell_size_mm`` gets coarser cells
(up to ``MAX_CELL_FRACTION`` of the offset); beyond that it is refused before
any large allocation. Marching cubes leaves triangles between vertices on the
exact offset (chordal error, about 0.1 mm at 1 mm cells); the deviation is
measured and reported.

Open scans. Most limb scans are open where the scanner stopped (the cuts).
Each open rim is closed first by a fan of triangles to its centroid
(:func:`close_rims`), so the distance field has a closed surface to be outside
of. The part of the
offset that wraps a cap is no skin: the trim keeps the splint region away from
the rims (:func:`skin_rims`, :func:`splintcad.mesh.trim.check_rims`).
Deviations are measured against the capped skin.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import igl
import numpy as np
import pymeshlab
import trimesh
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..errors import StageError
from ..threads import run_all
from .scan import boundary_components, fan_caps

MEASURE_SAMPLES = 20_000
#: Grid points of the distance field at most (about 40 bytes each at the peak).
MAX_FIELD_CELLS = 12_000_000
#: Coarsest cell, as a fraction of the offset, before a scan is refused.
MAX_CELL_FRACTION = 1.0
#: Skin kept beyond the splint region's planes for the offset, mm on top of the offset distance.
CROP_MARGIN_MM = 10.0
# Marching-cubes corner order (libigl, as VTK): (x, y, z) offsets of a cell's 8 corners.
_CORNERS = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)])


@dataclass(frozen=True)
class OffsetReport:
    """How close the offset surface is to the exact offset (between the region's planes when the skin
    was cropped to them). Lengths in mm."""

    offset_mm: float
    cell_size_mm: float
    vertices: int
    faces: int
    vertex_deviation_max_mm: float  # |distance to skin - offset| at vertices
    face_deviation_max_mm: float  # ... at triangle centroids (chordal error)
    face_deviation_mean_mm: float
    self_intersecting_faces: int
    open_rims: int = 0  # rims of the skin capped before the distance field
    cap_faces: int = 0  # triangles of those caps
    field_cells: int = 0  # grid points of the distance field
    exact_points: int = 0  # of those, given the exact distance (the narrow band)
    cropped_faces: int = 0  # skin triangles beyond the region's planes (+ CROP_MARGIN_MM), left out

    def as_dict(self) -> dict:
        return self.__dict__.copy()


def skin_rims(skin: trimesh.Trimesh) -> tuple[np.ndarray, ...]:
    """The skin's open rims, each as its (n, 2, 3) boundary segments in mm, longest first."""
    boundary, comp = boundary_components(skin)
    if len(boundary) == 0:
        return ()
    seg = np.asarray(skin.vertices)[boundary]
    rims = [seg[comp == k] for k in range(int(comp.max()) + 1)]
    rims.sort(key=lambda r: -np.linalg.norm(r[:, 1] - r[:, 0], axis=1).sum())
    return tuple(rims)


def close_rims(skin: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int, int]:
    """``skin`` with every open rim closed by a fan of triangles to the rim's centroid:
    (closed mesh, rims, cap triangles).

    A fan needs no manifold rim and seals what a hole filler would leave open:
    the field needs a surface to be outside of, not a manifold. A hollow cast
    (inner and outer wall, open at a ring-shaped cut) is sealed across the
    whole ring, so the offset wraps only its outside; MeshLab's hole filling
    would fill the ring alone and leave the cavity to be offset too.
    """
    boundary, comp = boundary_components(skin)
    if len(boundary) == 0:
        return skin, 0, 0
    closed, added = fan_caps(skin)
    return closed, int(comp.max()) + 1, added


def crop_to_slab(skin: trimesh.Trimesh, planes, margin_mm: float) -> tuple[trimesh.Trimesh, int]:
    """``skin`` without the faces farther than ``margin_mm`` outside any of ``planes`` (each with a
    ``point`` and a ``normal`` towards the kept side, mm): (cropped skin, faces dropped).

    A face is kept whole when any of its vertices is within the margin, so every
    new rim lies beyond the margin. The offset inside the planes is the same as
    the whole skin's when ``margin_mm`` exceeds the offset distance by more than a
    field cell: a point there is ``offset_mm`` from its nearest skin, which the crop
    keeps, and the caps of the new rims are too far to matter. The trim then cuts
    at the planes, so the distance field needs to cover only the splint's region
    (plus the margin), not the whole scan.
    """
    v = np.asarray(skin.vertices, float)
    inside = np.ones(len(v), bool)
    for plane in planes:
        normal = np.asarray(plane.normal, float)
        inside &= (v - np.asarray(plane.point, float)) @ (normal / np.linalg.norm(normal)) >= -margin_mm
    keep = inside[np.asarray(skin.faces)].any(axis=1)
    dropped = int(np.count_nonzero(~keep))
    if dropped == 0 or not keep.any():
        return skin, 0
    faces = np.asarray(skin.faces)[keep]
    used = np.unique(faces)
    remap = np.full(len(v), -1, np.int64)
    remap[used] = np.arange(len(used))
    return trimesh.Trimesh(v[used], remap[faces], process=False), dropped


def field_cell_size(bounds: np.ndarray, offset_mm: float, cell_size_mm: float) -> tuple[float, int]:
    """The distance field's cell (mm) and grid point count for a skin with ``bounds``.

    ``cell_size_mm``, or the smallest coarser cell that keeps the grid within
    ``MAX_FIELD_CELLS``. Raises :class:`StageError` when even a cell of
    ``MAX_CELL_FRACTION`` x the offset would not.
    """
    extent = np.ptp(np.asarray(bounds, float), axis=0)

    def points(cell: float) -> int:
        return int(np.prod(np.ceil((extent + 2 * (offset_mm + 3 * cell)) / cell) + 1))

    cell = float(cell_size_mm)
    while points(cell) > MAX_FIELD_CELLS:
        cell *= 1.05
        if cell > MAX_CELL_FRACTION * offset_mm:
            raise StageError(
                f"the scan's bounding box is {' x '.join(f'{e:.0f}' for e in extent)} mm: its offset would need "
                f"{points(cell_size_mm) / 1e6:.0f} million distance-field cells at {cell_size_mm:g} mm (at most "
                f"{MAX_FIELD_CELLS / 1e6:.0f} million): crop the scan to the limb segment the splint covers, "
                f"check its units (--units/--scale), or give a larger bar_radius_mm/clearance_mm")
    return cell, points(cell)


def _skin_samples(vertices: np.ndarray, faces: np.ndarray, spacing: float,
                  ks: np.ndarray | None = None, with_vertices: bool = True) -> np.ndarray:
    """Points on the triangles, every point of the surface within ``spacing`` of one.

    Each triangle is cut into k x k similar ones (k = longest edge / spacing) and
    their corners taken, grouped by k so that the work is vectorised. ``ks``: only
    the groups of these k (default all); ``with_vertices``: the mesh's vertices too.
    """
    tri = vertices[faces]
    k_of = _subdivisions(tri, spacing)
    out = [vertices] if with_vertices else [np.zeros((0, 3))]
    for k in (np.unique(k_of[k_of > 1]) if ks is None else ks):
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        inner = (i + j <= k) & ~((i + j == 0) | (i == k) | (j == k))  # triangle corners are vertices
        a, b = i[inner] / k, j[inner] / k
        w = np.column_stack([1 - a - b, a, b])
        out.append(np.einsum("mk,tkd->tmd", w, tri[k_of == k]).reshape(-1, 3))
    return np.vstack(out)


def _subdivisions(tri: np.ndarray, spacing: float) -> np.ndarray:
    """(m,) k per triangle of :func:`_skin_samples`: its longest edge over ``spacing``, rounded up."""
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    return np.maximum(1, np.ceil(longest / spacing).astype(np.int64))


def _unmarked(vertices: np.ndarray, faces: np.ndarray, lo: np.ndarray, cell: float,
              shape: tuple[int, ...]) -> np.ndarray:
    """The grid points (bool, ``shape``) that no skin sample (:func:`_skin_samples` at half a cell)
    rounds to. The samples are made in two shares of the subdivision groups side by side
    (:func:`splintcad.threads.run_all`): each group's points are the same, and the marks a set."""
    k_of = _subdivisions(vertices[faces], cell / 2)
    ks, counts = np.unique(k_of[k_of > 1], return_counts=True)
    work = counts * ((ks + 1) * (ks + 2) // 2)  # about the points of each group
    share = np.zeros(len(ks), bool)  # greedy halves of the work, the largest groups first
    load = [0, 0]
    for g in np.argsort(-work, kind="stable"):
        side = int(load[1] < load[0])
        share[g] = bool(side)
        load[side] += int(work[g])
    top = np.array(shape) - 1

    def marks(part: np.ndarray, with_vertices: bool) -> np.ndarray:
        samples = _skin_samples(vertices, faces, cell / 2, ks=part, with_vertices=with_vertices)
        ijk = np.clip(np.rint((samples - lo) / cell).astype(np.int64), 0, top)
        return np.ravel_multi_index(tuple(ijk.T), shape)

    unmarked = np.ones(shape, bool)
    flat = unmarked.reshape(-1)
    for found in run_all([lambda: marks(ks[~share], True), lambda: marks(ks[share], False)]):
        flat[found] = False
    return unmarked


#: Grid slabs (along the longest axis) whose distance transforms are computed side by side.
FIELD_SLABS = 2


def _distance_field(unmarked: np.ndarray, cell: float, reach_mm: float, also: Callable[[], object] | None = None,
                    slabs: int = FIELD_SLABS) -> tuple[np.ndarray, object]:
    """SciPy's Euclidean distance transform of ``unmarked`` (mm, ``cell`` per grid step), exact
    wherever it is at most ``reach_mm``; elsewhere above ``reach_mm`` (maybe not the whole grid's
    value), and the result of ``also`` (run alongside).

    The grid is cut into ``slabs`` slabs along its longest axis, each transformed with
    ``reach_mm`` of grid either side (threads, :func:`splintcad.threads.run_all`): a point at most
    ``reach_mm`` from its nearest mark has that mark within its widened slab, so its value is the
    whole grid's (the same integer steps; a point farther away has no nearer mark in the slab).
    """
    axis = int(np.argmax(unmarked.shape))
    n = unmarked.shape[axis]
    pad = int(np.ceil(reach_mm / cell)) + 1
    cuts = np.linspace(0, n, slabs + 1).round().astype(int)
    if slabs <= 1 or n < slabs * 2 * pad:  # slabs that small would each transform nearly the whole grid
        jobs = [lambda: ndimage.distance_transform_edt(unmarked, sampling=cell)]
        field = None
    else:
        field = np.empty(unmarked.shape)

        def slab(a: int, b: int) -> None:
            lo, hi = max(0, a - pad), min(n, b + pad)
            part = ndimage.distance_transform_edt(np.take(unmarked, np.arange(lo, hi), axis=axis), sampling=cell)
            keep = [slice(None)] * unmarked.ndim
            keep[axis] = slice(a - lo, b - lo)
            into = [slice(None)] * unmarked.ndim
            into[axis] = slice(a, b)
            field[tuple(into)] = part[tuple(keep)]

        jobs = [lambda a=a, b=b: slab(a, b) for a, b in zip(cuts[:-1], cuts[1:])]
    results = run_all(jobs + ([also] if also is not None else []))
    return (results[0] if field is None else field), (results[-1] if also is not None else None)


def _border_connected(mask: np.ndarray) -> np.ndarray:
    """The part of ``mask`` 6-connected to the grid's border."""
    labels, _ = ndimage.label(mask)
    border = np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(),
                                       labels[:, :, [0, -1]].ravel()]))
    return np.isin(labels, border[border > 0])


def _largest(mask: np.ndarray) -> np.ndarray:
    """The largest 6-connected part of ``mask``."""
    labels, n = ndimage.label(mask)
    if n <= 1:
        return mask
    return labels == 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))


def offset_field(vertices: np.ndarray, faces: np.ndarray, offset_mm: float,
                 cell: float, slabs: int = FIELD_SLABS) -> tuple[np.ndarray, np.ndarray, int]:
    """Marching-cubes mesh (vertices, faces) of the outer offset, and the exact-distance point count.

    ``slabs``: the distance transform's slabs (:func:`_distance_field`); the mesh is the same for any.
    """
    vertices = np.asarray(vertices, float)
    faces = np.asarray(faces, np.int64)
    lo = vertices.min(axis=0) - (offset_mm + 3 * cell)
    shape = tuple(int(n) for n in np.ceil((np.ptp(vertices, axis=0) + 2 * (offset_mm + 3 * cell)) / cell) + 1)
    unmarked = _unmarked(vertices, faces, lo, cell, shape)
    # Exact up to well past every value used below (the band, the sides, the corners of the cells
    # the iso-surface crosses: within about 2 tol + a cell diagonal of the offset); checked below.
    reach = offset_mm + 6 * cell
    # Outside the skin: the unmarked points connected to the border (labelled alongside).
    field, outside = _distance_field(unmarked, cell, reach, also=lambda: _border_connected(unmarked), slabs=slabs)
    del unmarked
    tol = cell / 2 + cell * np.sqrt(3) / 2
    band = np.flatnonzero(outside.reshape(-1) & (np.abs(field.reshape(-1) - offset_mm) <= cell + tol))
    points = lo + cell * np.column_stack(np.unravel_index(band, shape))
    sq, _, _ = igl.point_mesh_squared_distance(points, vertices, faces)
    flat = field.reshape(-1)
    flat[band] = np.sqrt(sq)
    # Inside the skin is solid (no inner sheet); islands of the iso-level outside are dropped.
    field[~outside] = offset_mm - cell
    solid = _largest(field <= offset_mm)
    field[~solid & (field <= offset_mm)] = offset_mm + cell
    # Cells with corners on both sides of the offset, in libigl's corner order.
    cells = _crossing_cells(solid)
    corners = cells[:, None, :] + _CORNERS[None]
    flat_corner = np.ravel_multi_index(tuple(corners.reshape(-1, 3).T), shape)
    used, inverse = np.unique(flat_corner, return_inverse=True)
    if slabs > 1 and np.any(flat[used] > reach):  # a corner beyond the slabs' exact reach: the whole grid
        return offset_field(vertices, faces, offset_mm, cell, slabs=1)
    grid_points = lo + cell * np.column_stack(np.unravel_index(used, shape))
    mv, mf, _ = igl.marching_cubes(np.ascontiguousarray(flat[used]), grid_points,
                                   inverse.reshape(-1, 8).astype(np.int64), offset_mm)
    return mv, mf, len(band)


def _crossing_cells(side: np.ndarray) -> np.ndarray:
    """(c, 3) grid index of every cell whose corners lie on both sides (``side``, per grid point), in
    C order: found for two halves of the first axis side by side, and joined (the same order)."""
    n = tuple(s - 1 for s in side.shape)
    half = n[0] // 2

    def crossing(a: int, b: int) -> np.ndarray:
        any_in = np.zeros((b - a, *n[1:]), bool)
        all_in = np.ones((b - a, *n[1:]), bool)
        for dx, dy, dz in _CORNERS:
            view = side[a + dx:b + dx, dy:dy + n[1], dz:dz + n[2]]
            any_in |= view
            all_in &= view
        found = np.column_stack(np.nonzero(any_in & ~all_in))
        found[:, 0] += a
        return found

    return np.vstack(run_all([lambda: crossing(0, half), lambda: crossing(half, n[0])]))


def _outer_piece(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """The piece (by shared vertices) with the largest bounding box, and the number of pieces."""
    n = len(vertices)
    rows = faces[:, [0, 1, 2]].ravel()
    cols = faces[:, [1, 2, 0]].ravel()
    count, label = connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)),
                                        directed=False)
    if count <= 1:
        return vertices, faces, count
    lo = np.full((count, 3), np.inf)
    hi = np.full((count, 3), -np.inf)
    np.minimum.at(lo, label, vertices)
    np.maximum.at(hi, label, vertices)
    keep = int(np.argmax(np.prod(np.nan_to_num(hi - lo, neginf=0.0), axis=1)))
    kept_faces = faces[label[faces[:, 0]] == keep]
    used = np.flatnonzero(label == keep)
    remap = np.full(n, -1, np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[kept_faces], count


def offset_surface(skin: trimesh.Trimesh, offset_mm: float,
                   cell_size_mm: float = 1.0, planes=()) -> tuple[trimesh.Trimesh, OffsetReport]:
    """The closed surface at distance ``offset_mm`` outside ``skin``.

    Args:
        skin: outward-wound skin mesh in mm, closed or open at rims (capped first).
        offset_mm: distance from the skin, mm (bar radius + clearance).
        cell_size_mm: voxel size of the distance field; smaller is closer to the
            exact offset and slower (coarsened for very large scans, see the module).
        planes: the splint region's bounding planes (``point``, ``normal`` to the
            kept side); the skin is cropped ``offset_mm + CROP_MARGIN_MM`` beyond
            them first (:func:`crop_to_slab`), so the offset is exact inside them
            and costs what the region needs. Default: the whole skin.

    Raises:
        StageError: when the scan is too large for the distance field, or the
            iso-surface is not closed.
    """
    if offset_mm <= 0:
        raise ValueError(f"offset_mm must be > 0, got {offset_mm}")
    cropped, dropped = crop_to_slab(skin, planes, offset_mm + CROP_MARGIN_MM) if planes else (skin, 0)
    closed, capped, cap_faces = close_rims(cropped)
    rims = len(skin_rims(skin)) if dropped else capped  # the scan's own open rims, not the crop's
    cell, cells = field_cell_size(closed.bounds, offset_mm, cell_size_mm)
    mv, mf, exact = offset_field(closed.vertices, closed.faces, offset_mm, cell)
    mv, mf, pieces = _outer_piece(mv, mf)
    # Closed or not is a matter of the faces alone: checked while the folds are smoothed.
    (mv, crossing), watertight = run_all([lambda: _unfold(mv, mf),
                                          lambda: trimesh.Trimesh(mv, mf, process=False).is_watertight])
    mesh = trimesh.Trimesh(mv, mf, process=False)
    if not watertight:
        raise StageError(f"offset surface is not closed ({pieces} pieces, {capped} open rims capped): "
                         f"the scan may have defects its repair did not mend; please report it with the scan")
    if _signed_volume(mesh.vertices, mesh.faces) < 0:
        mesh.invert()
    report = measure_offset(closed, mesh, offset_mm, cell, crossing, planes if dropped else ())
    report = OffsetReport(**{**report.as_dict(), "open_rims": rims, "cap_faces": cap_faces,
                             "field_cells": cells, "exact_points": exact, "cropped_faces": dropped})
    return mesh, report


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume (mm^3) a closed mesh encloses, negative when it is wound inwards (its sign is all the
    offset needs; trimesh's ``volume`` computes the whole inertia tensor for it)."""
    tri = np.asarray(vertices, float)[np.asarray(faces)]
    return float(np.einsum("ij,ij->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) / 6.0


def measure_offset(skin: trimesh.Trimesh, mesh: trimesh.Trimesh, offset_mm: float,
                   cell_size_mm: float = float("nan"), self_intersecting: int = -1, planes=()) -> OffsetReport:
    """Deviation of ``mesh`` from the exact offset of ``skin``, at vertices and centroids.

    Measured on at most ``MEASURE_SAMPLES`` vertices and as many centroids, drawn
    with a fixed seed (exact point-to-triangle distances, libigl); with ``planes``
    only between them (the region the trim keeps: a cropped skin's caps are no skin).
    """
    rng = np.random.default_rng(0)

    def sample(points: np.ndarray) -> np.ndarray:
        for plane in planes:
            normal = np.asarray(plane.normal, float)
            points = points[(points - np.asarray(plane.point, float)) @ normal >= 0]
        if len(points) <= MEASURE_SAMPLES:
            return points
        return points[np.sort(rng.choice(len(points), MEASURE_SAMPLES, replace=False))]

    v, f = np.asarray(skin.vertices, float), np.asarray(skin.faces, np.int64)
    at_vertices = sample(np.asarray(mesh.vertices, float))
    at_centres = sample(np.asarray(mesh.triangles_center, float))
    # One tree for both sets (each point's distance is its own).
    d = np.sqrt(igl.point_mesh_squared_distance(np.vstack([at_vertices, at_centres]), v, f)[0])
    dv, df = d[:len(at_vertices)], d[len(at_vertices):]
    return OffsetReport(offset_mm=offset_mm, cell_size_mm=cell_size_mm, vertices=len(mesh.vertices),
                        faces=len(mesh.faces), vertex_deviation_max_mm=float(np.abs(dv - offset_mm).max()),
                        face_deviation_max_mm=float(np.abs(df - offset_mm).max()),
                        face_deviation_mean_mm=float(np.abs(df - offset_mm).mean()),
                        self_intersecting_faces=self_intersecting)


def self_intersecting_faces(vertices: np.ndarray, faces: np.ndarray, also: Callable[[], object] | None = None):
    """(m,) bool: the faces that intersect another face of the same mesh (MeshLab's test).

    MeshLab tests each candidate pair of faces in one order only, the later face
    against the earlier, while a per-face flag bit is free in the process; some
    of its filters (re-orient coherently, close holes, topological measures)
    leave flag bits taken, and after a few calls every pair is tested in both
    orders. The test is not symmetric for faces sharing a vertex, so the answer
    depended on what the process had run before. Asked for the faces in both
    orders and united, it is the both-ways answer whatever ran before.

    The two orders are tested side by side (:func:`splintcad.threads.run_all`;
    each in its own MeshSet, so the only state they share is that flag counter,
    whose value the united answer does not depend on). ``also`` (a callable)
    runs alongside; with it the result is ``(hit, also())``.
    """
    vertices = np.asarray(vertices, float)
    faces = np.asarray(faces, np.int32)
    orders = (slice(None), slice(None, None, -1))

    def selected(order: slice) -> np.ndarray:
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertices, np.ascontiguousarray(faces[order])))
        ms.compute_selection_by_self_intersections_per_face()
        return ms.current_mesh().face_selection_array()

    found = run_all([lambda order=order: selected(order) for order in orders] + ([also] if also else []))
    hit = np.zeros(len(faces), bool)
    for order, sel in zip(orders, found):
        hit[order] |= sel
    return (hit, found[-1]) if also else hit


def _unfold(vertices: np.ndarray, faces: np.ndarray, rounds: int = 10) -> tuple[np.ndarray, int]:
    """Smooth away marching-cubes folds: a few pairs of cell-sized triangles
    folded onto each other where the iso-surface grazes a voxel. Two Laplacian
    steps on the folded faces and their neighbours untangle them and move
    nothing else. Returns the new vertices and the number of self-intersecting
    faces left.

    MeshLab smooths only the folds' neighbourhood (the faces round the folded
    faces' neighbours: every smoothed vertex keeps its whole ring), not the
    whole mesh, and after a round only the faces near a moved vertex are tested
    again (:func:`_retest`): the same answer as on the whole mesh, in a fraction
    of the time on a large offset."""
    v = np.asarray(vertices, float).copy()
    f = np.asarray(faces, np.int64)
    hit, reach = self_intersecting_faces(v, f, also=lambda: _Reach(v, f))

    def touching(vertex_mask: np.ndarray) -> np.ndarray:
        return vertex_mask[f].any(axis=1)

    for _ in range(rounds):
        if not hit.any():
            break
        marked = np.zeros(len(v), bool)
        marked[f[hit]] = True
        smoothed = np.zeros(len(v), bool)
        smoothed[f[touching(marked)]] = True  # the vertices of the dilated selection
        around = np.flatnonzero(touching(smoothed))
        used, local = np.unique(f[around], return_inverse=True)
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(v[used], local.reshape(-1, 3).astype(np.int32),
                                   f_scalar_array=hit[around].astype(float)))
        ms.compute_selection_by_condition_per_face(condselect="fq > 0.5")
        ms.apply_selection_dilatation()
        ms.apply_coord_laplacian_smoothing(stepsmoothnum=2, selected=True)
        moved = v.copy()
        moved[used] = ms.current_mesh().vertex_matrix()
        hit = _retest(v, moved, hit, reach)
        v = moved
    return v, int(np.count_nonzero(hit))


def _face_radius(tri: np.ndarray) -> np.ndarray:
    """(m,) distance of each triangle's farthest corner from its centroid: the triangle lies in that ball."""
    return np.linalg.norm(tri - tri.mean(axis=1)[:, None], axis=2).max(axis=1)


class _Reach:
    """Which faces can meet which: a k-d tree of the face centroids at the start of the fold
    smoothing, queried with the reach widened by how far any centroid has moved since (a superset)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from scipy.spatial import cKDTree

        self.faces = faces
        self.start = vertices[faces].mean(axis=1)
        self.tree = cKDTree(self.start)
        self.drift = 0.0  # largest centroid move so far, mm
        self.radius = float(_face_radius(vertices[faces]).max(initial=0.0))

    def near(self, points: np.ndarray, reach: float) -> np.ndarray:
        """Sorted ids of the faces whose centroid may now be within ``reach`` of one of ``points``."""
        found = self.tree.query_ball_point(points, reach + self.drift)
        return np.unique(np.concatenate([np.asarray(x, np.int64) for x in found]))


def _retest(before: np.ndarray, after: np.ndarray, hit: np.ndarray, reach: _Reach) -> np.ndarray:
    """:func:`self_intersecting_faces` of (``after``, ``reach.faces``), given ``hit`` for ``before``.

    Two faces that intersect have centroids at most two face radii apart (a
    face's radius: its farthest corner from its centroid, :func:`_face_radius`).
    Only a face within that reach of a moved face (at its old or new place) can
    change; each of those is tested among all the faces within reach of it, so
    its answer is the whole mesh's.
    """
    faces = reach.faces
    moved = np.any(before != after, axis=1)[faces].any(axis=1)
    if not moved.any():
        return hit
    new_centres = after[faces[moved]].mean(axis=1)
    reach.drift = max(reach.drift, float(np.linalg.norm(new_centres - reach.start[moved], axis=1).max()))
    reach.radius = max(reach.radius, float(_face_radius(after[faces[moved]]).max()))
    span = 2.0 * reach.radius * (1.0 + 1e-9)
    changed = reach.near(np.vstack([before[faces[moved]].mean(axis=1), new_centres]), span)
    tested = reach.near(after[faces[changed]].mean(axis=1), span)
    out = hit.copy()
    out[changed] = self_intersecting_faces(after, faces[tested])[np.searchsorted(tested, changed)]
    return out


def _self_intersections(mesh: trimesh.Trimesh) -> int:
    """Number of faces MeshLab finds intersecting another face of the same mesh."""
    return int(np.count_nonzero(self_intersecting_faces(mesh.vertices, mesh.faces)))
