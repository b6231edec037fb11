"""The rim band: thicker bars along the lattice's open edges, lying on the cut curve.

A splint's rims (its boundary loops: proximal, distal, thumb opening) press on
the skin where the splint ends and carry the edge's bending, so their bars get
``rim_bar_radius`` (default 1.25 x the bar radius). Before that, every rim node
is put back on the cut curve it belongs to (the nearest boundary loop of the
trimmed patch), so the rim follows that curve instead of zig-zagging about it
(the remesher moves rim nodes off it, up to a strut length on the paper's wrist;
the optimiser slides them back, ``optimizer = "off"`` does not); a loop whose
nodes then bunch up is spread evenly along its curve. A thicker bar
centred on the offset surface would reach ``rim_bar_radius - bar_radius`` into
the skin, so the rim nodes are then lifted by that much along the surface's
outward normal: rim bars touch the skin as the others do.

Holes are measured with the per-edge radii: a triangle with sides ``l_i`` and
bars of radius ``r_i`` keeps an open hole similar to itself, scaled by
``1 - sum(l_i r_i) / (2 A)``, so it is closed when ``sum(l_i r_i) >= 2 A``.
The rim band closes none: where a thick rim bar would leave its triangle less
than ``MIN_OPEN_SHARE`` of its size (a short-sided triangle at the rim, as an
unoptimised remesh leaves), that bar is thinned towards the bar radius.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from .lattice import Lattice, Surface

PROJECT_TOL_MM = 0.05  # rim nodes closer than this to their cut curve stay where they are
MIN_OPEN_SHARE = 0.2  # rim bars are thinned where a triangle's hole would keep less than this of its size
BUNCHED = 0.5  # a rim loop whose shortest edge is under this x its mean edge is respaced along its curve


@dataclass(frozen=True, eq=False)
class RimBand:
    """The lattice with its rim on the cut curve and lifted, and the radii per edge and node (mm)."""

    lattice: Lattice
    bar_radii: np.ndarray  # (k,) per ``lattice.edges``
    node_radii: np.ndarray  # (n,) per vertex
    facts: dict


def rim_band(lattice: Lattice, rim_radius_mm: float, node_radius_factor: float,
             node_radius_mm: float | None = None) -> RimBand:
    """Rim nodes on the cut curve, rim bars ``rim_radius_mm`` thick (lifted to clear the skin).

    Node spheres are ``node_radius_factor`` x their thickest bar, or
    ``node_radius_mm`` where that is given (but never thinner than the rim factor
    needs at rim nodes).
    """
    r = lattice.bar_radius_mm
    edges = lattice.edges
    rim_edge = np.zeros(len(edges), bool)
    bnd = lattice.boundary_edges
    if len(bnd):
        key = edges[:, 0] * len(lattice.vertices) + edges[:, 1]
        bkey = np.sort(bnd, axis=1)
        rim_edge = np.isin(key, bkey[:, 0] * len(lattice.vertices) + bkey[:, 1])
    rim_node = np.zeros(len(lattice.vertices), bool)
    rim_node[edges[rim_edge].ravel()] = True
    v = lattice.vertices.copy()
    moved = np.zeros(0)
    respaced = 0
    if lattice.surface is not None and rim_node.any():
        curve = _cut_curve(lattice.surface)
        if len(curve):
            idx = np.flatnonzero(rim_node)
            target, dist = _closest_on_segments(v[idx], curve)
            far = dist > PROJECT_TOL_MM
            trial = v.copy()
            trial[idx[far]] = target[far]
            v = _accept(lattice.vertices, trial, lattice.faces, r)
            moved = dist[far & (v[idx] == trial[idx]).all(axis=1)]
            v, respaced = _respace(lattice, v, lattice.surface)
    lift = max(rim_radius_mm - r, 0.0)
    if lift > 0 and rim_node.any():
        support = lattice.support
        # The support's own libigl AABB tree (built by the earlier stages): the closest triangles.
        _, tri, _ = support.closest(v[rim_node])
        v[rim_node] += lift * support.mesh.face_normals[tri]
    radii = np.where(rim_edge, rim_radius_mm, r)
    out = Lattice(v, lattice.faces, r, lattice.surface)
    radii, thinned = _keep_holes_open(out, radii, rim_edge, r)
    thickest = np.zeros(len(v))
    np.maximum.at(thickest, edges.ravel(), np.repeat(radii, 2))
    node = node_radius_factor * np.where(thickest > 0, thickest, r)
    if node_radius_mm is not None:
        node = np.where(rim_node, np.maximum(node_radius_mm, node_radius_factor * rim_radius_mm), node_radius_mm)
    closed = closed_holes(out, radii)
    facts = {
        "rim_bar_radius_mm": rim_radius_mm, "rim_bars": int(rim_edge.sum()), "rim_nodes": int(rim_node.sum()),
        "rim_nodes_put_on_cut_curve": len(moved),
        "rim_off_curve_max_mm_before": round(float(moved.max()), 3) if len(moved) else 0.0,
        "rim_loops_respaced": respaced, "rim_lift_mm": round(lift, 3), "rim_bars_thinned": thinned,
        "closed_holes_with_rim_bars": closed,
        "rim_edge_length_min_mm": round(float(out.edge_lengths[rim_edge].min()), 3) if rim_edge.any() else None,
    }
    return RimBand(out, radii, node, facts)


def _edge_index(lattice: Lattice) -> np.ndarray:
    """(f, 3) index into ``lattice.edges`` of each face's sides (a, b), (b, c), (c, a)."""
    n = len(lattice.vertices)
    key = lattice.edges[:, 0] * n + lattice.edges[:, 1]
    order = np.argsort(key)
    f = lattice.faces
    out = np.empty(f.shape, int)
    for i in range(3):
        a, b = f[:, i], f[:, (i + 1) % 3]
        out[:, i] = order[np.searchsorted(key[order], np.minimum(a, b) * n + np.maximum(a, b))]
    return out


def _keep_holes_open(lattice: Lattice, radii: np.ndarray, rim_edge: np.ndarray,
                     bar_radius: float) -> tuple[np.ndarray, int]:
    """Rim bars thinned (never below ``bar_radius``) where they would close their triangle's hole.

    A triangle's hole keeps the linear share ``1 - sum(l_i r_i) / (2 A)`` of the
    triangle; where the rim bars would bring it under ``MIN_OPEN_SHARE`` (or under
    what uniform bars leave, if that is less), the triangle's rim bars lose the
    excess radius, shared in proportion to their lengths. Each rim bar lies in
    one triangle, so the triangles do not compete. Returns the radii and the
    number of rim bars thinned.
    """
    v, f = lattice.vertices, lattice.faces
    idx = _edge_index(lattice)
    side = np.stack([np.linalg.norm(v[f[:, (i + 1) % 3]] - v[f[:, i]], axis=1) for i in range(3)], axis=1)
    double_area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    uniform_share = 1.0 - side.sum(axis=1) * bar_radius / np.maximum(double_area, 1e-12)
    target = np.minimum(MIN_OPEN_SHARE, np.maximum(uniform_share, 0.0))
    allowed = (1.0 - target) * double_area  # sum(l_i r_i) may reach this
    excess = (side * radii[idx]).sum(axis=1) - allowed
    on_rim = rim_edge[idx]
    rim_len = (side * on_rim).sum(axis=1)
    bad = (excess > 0) & (rim_len > 0)
    out = radii.copy()
    if bad.any():
        cut = excess[bad] / rim_len[bad]  # the same radius off each of the triangle's rim bars
        e = idx[bad][on_rim[bad]]
        out[e] = np.maximum(radii[e] - np.repeat(cut, on_rim[bad].sum(axis=1)), bar_radius)
    return out, int(np.count_nonzero(out < radii))


def closed_holes(lattice: Lattice, bar_radii: np.ndarray) -> int:
    """Triangles whose bars (radius per ``lattice.edges``) leave no open hole."""
    v, f = lattice.vertices, lattice.faces
    side = np.stack([np.linalg.norm(v[f[:, (i + 1) % 3]] - v[f[:, i]], axis=1) for i in range(3)], axis=1)
    total = (side * bar_radii[_edge_index(lattice)]).sum(axis=1)
    double_area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    return int(np.count_nonzero(total >= double_area))


def _respace(lattice: Lattice, v: np.ndarray, surface: Surface) -> tuple[np.ndarray, int]:
    """Rim nodes of a bunched loop (shortest rim edge under ``BUNCHED`` x the loop's mean) spread
    evenly along their cut curve, in their order; moves that flip a triangle are undone.
    Returns the vertices and the number of loops respaced."""
    curves = [surface.vertices[np.r_[lp, lp[:1]]] for lp in surface.boundary_loops]
    if not curves:
        return v, 0
    out = v.copy()
    count = 0
    for loop in lattice.boundary_loops:
        p = v[loop]
        lengths = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
        if len(loop) < 4 or lengths.min() >= BUNCHED * lengths.mean():
            continue
        # The cut curve this loop lies on, and each node's arc-length position along it.
        fits = [_closest_on_segments(p, np.stack([c[:-1], c[1:]], axis=1))[1].mean() for c in curves]
        c = curves[int(np.argmin(fits))]
        seg = np.stack([c[:-1], c[1:]], axis=1)
        cum = np.r_[0.0, np.cumsum(np.linalg.norm(c[1:] - c[:-1], axis=1))]
        total = cum[-1]
        d = seg[:, 1] - seg[:, 0]
        s = np.clip(((p[:, None] - seg[None, :, 0]) * d[None]).sum(-1) / np.maximum((d * d).sum(-1), 1e-18)[None], 0, 1)
        e = np.linalg.norm(p[:, None] - (seg[None, :, 0] + s[..., None] * d[None]), axis=-1)
        k = np.argmin(e, axis=1)
        pos = cum[k] + s[np.arange(len(p)), k] * np.linalg.norm(d[k], axis=1)
        step = np.mod(np.diff(np.r_[pos, pos[:1]]), total)
        sign = 1.0 if np.median(step) < 0.5 * total else -1.0  # the loop runs along the curve or against it
        new = np.mod(pos[0] + sign * np.arange(len(p)) * total / len(p), total)
        j = np.clip(np.searchsorted(cum, new, side="right") - 1, 0, len(seg) - 1)
        frac = (new - cum[j]) / np.maximum(cum[j + 1] - cum[j], 1e-12)
        trial = out.copy()
        trial[loop] = seg[j, 0] + frac[:, None] * d[j]
        out = _accept(out, trial, lattice.faces, lattice.bar_radius_mm)
        count += 1
    return out, count


def _cut_curve(surface: Surface) -> np.ndarray:
    """(s, 2, 3) boundary segments of the trimmed patch: the cut curves."""
    loops = surface.boundary_loops
    if not loops:
        return np.zeros((0, 2, 3))
    return np.concatenate([np.stack([surface.vertices[lp], surface.vertices[np.roll(lp, -1)]], axis=1)
                           for lp in loops])


def _closest_on_segments(points: np.ndarray, segs: np.ndarray, chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on a set of segments (s, 2, 3) and their distances, per point."""
    a, d = segs[:, 0], segs[:, 1] - segs[:, 0]
    dd = np.maximum((d * d).sum(axis=1), 1e-18)
    best = np.zeros_like(points)
    dist = np.full(len(points), np.inf)
    for start in range(0, len(points), chunk):  # chunks bound the (p, s) temporaries
        p = points[start:start + chunk]
        s = np.clip(((p[:, None] - a[None]) * d[None]).sum(-1) / dd[None], 0, 1)
        q = a[None] + s[..., None] * d[None]
        e = np.linalg.norm(p[:, None] - q, axis=-1)
        k = np.argmin(e, axis=1)
        rows = np.arange(len(p))
        best[start:start + chunk] = q[rows, k]
        dist[start:start + chunk] = e[rows, k]
    return best, dist


def _accept(before: np.ndarray, trial: np.ndarray, faces: np.ndarray, bar_radius: float) -> np.ndarray:
    """``trial`` vertex positions, but moves undone where a triangle would flip, nearly collapse, or
    keep less of an open hole (bars of ``bar_radius``) than ``MIN_OPEN_SHARE`` and than before;
    repeated until no triangle is made worse (undoing one move can spoil a neighbour)."""
    def normals(v):
        return np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])

    def share(v, n):
        perimeter = sum(np.linalg.norm(v[faces[:, (i + 1) % 3]] - v[faces[:, i]], axis=1) for i in range(3))
        return 1.0 - perimeter * bar_radius / np.maximum(np.linalg.norm(n, axis=1), 1e-12)

    n0 = normals(before)
    s0 = share(before, n0)
    out = trial.copy()
    for _ in range(20):
        n1 = normals(out)
        flat = (n0 * n1).sum(axis=1) <= 0.2 * np.linalg.norm(n0, axis=1) * np.linalg.norm(n1, axis=1)
        shut = share(out, n1) < np.minimum(MIN_OPEN_SHARE, s0) - 1e-9
        bad = np.unique(faces[flat | shut].ravel())
        bad = bad[(out[bad] != before[bad]).any(axis=1)]
        if len(bad) == 0:
            break
        out[bad] = before[bad]
    return out
