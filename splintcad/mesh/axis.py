"""Limb axis from the geometry, and the cross-section profile along it.

The axis is the principal direction of the skin surface (area-weighted PCA of
the triangle centroids, so scan density does not bias it). Its sign is chosen
so that ``t`` grows from the distal end (hand, foot) to the proximal end: the
distal end is the one whose last 15 % of length has the smaller mean
cross-section, which holds for a forearm (wrist narrower than the elbow) and for
a scan ending in a hand (digits are thin).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


@dataclass(frozen=True, eq=False)
class LimbAxis:
    """A limb's axis line and frame. Lengths in mm.

    ``t`` (mm along ``direction`` from ``origin``) runs from ``t_distal`` at the
    distal end of the scan to ``t_proximal`` at the proximal end.
    """

    origin: np.ndarray  # (3,) a point on the axis
    direction: np.ndarray  # (3,) unit, distal -> proximal
    u: np.ndarray  # (3,) unit, second principal direction (cross-section width)
    v: np.ndarray  # (3,) unit, third principal direction (cross-section depth)
    t_distal: float
    t_proximal: float

    @property
    def length_mm(self) -> float:
        return self.t_proximal - self.t_distal

    def point(self, t: float | np.ndarray) -> np.ndarray:
        """Point(s) on the axis at axial coordinate ``t`` mm."""
        return self.origin + np.multiply.outer(np.asarray(t, float), self.direction)

    def coordinates(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) coordinates (t, u, v) of points in the axis frame, mm."""
        d = np.asarray(points, float) - self.origin
        return np.stack([d @ self.direction, d @ self.u, d @ self.v], axis=-1)

    def as_dict(self) -> dict:
        return {"origin": self.origin.tolist(), "direction": self.direction.tolist(),
                "u": self.u.tolist(), "v": self.v.tolist(),
                "t_distal": self.t_distal, "t_proximal": self.t_proximal, "length_mm": self.length_mm}


@dataclass(frozen=True, eq=False)
class Profile:
    """Cross-sections of the skin perpendicular to the axis, sampled along it.

    Arrays are indexed by section; ``t`` in mm along the axis.
    """

    t: np.ndarray  # (k,) axial positions, mm
    loops: np.ndarray  # (k,) number of closed section curves (1 = one limb, >1 = digits)
    width_mm: np.ndarray  # (k,) extent of the largest section along the axis frame's u
    depth_mm: np.ndarray  # (k,) ... along v
    perimeter_mm: np.ndarray  # (k,) perimeter of the largest section
    centre: np.ndarray  # (k, 3) centroid of the largest section curve

    def as_dict(self) -> dict:
        return {k: getattr(self, k).round(3).tolist() for k in
                ("t", "loops", "width_mm", "depth_mm", "perimeter_mm")}


def limb_axis(mesh: trimesh.Trimesh) -> LimbAxis:
    """The principal axis of a skin mesh, oriented distal -> proximal."""
    centres = mesh.triangles_center
    weights = mesh.area_faces / mesh.area
    origin = weights @ centres
    d = centres - origin
    cov = (d * weights[:, None]).T @ d
    _, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    direction, u, v = vecs[:, 2], vecs[:, 1], vecs[:, 0]
    # eigh's signs are arbitrary: fix u and v deterministically, then orient the axis.
    u = u * (1 if u[np.argmax(np.abs(u))] > 0 else -1)
    t = mesh.vertices @ direction - origin @ direction
    radial = np.linalg.norm((mesh.vertices - origin) - np.outer(t, direction), axis=1)
    lo, hi = t.min(), t.max()
    band = 0.15 * (hi - lo)
    low_end, high_end = radial[t < lo + band].mean(), radial[t > hi - band].mean()
    if high_end < low_end:  # the high end is distal: flip so t grows proximally
        direction, t, lo, hi = -direction, -t, -hi, -lo
    v = np.cross(direction, u)
    return LimbAxis(origin, direction, u, v, float(lo), float(hi))


@dataclass(frozen=True, eq=False)
class Section:
    """The skin's curves in one plane perpendicular to the axis, at ``t`` mm.

    ``segments`` (n, 2, 3) world points; ``labels`` (n,) the closed curve each
    segment belongs to; ``loop_length`` (loops,) each curve's length, mm.
    """

    index: int  # position in the list of heights given to :func:`sections`
    t: float
    segments: np.ndarray
    labels: np.ndarray
    lengths: np.ndarray  # (n,) segment lengths, mm
    loop_length: np.ndarray


def sections(mesh: trimesh.Trimesh, axis: LimbAxis, step_mm: float = 2.0) -> tuple[np.ndarray, list[Section]]:
    """The skin cut every ``step_mm`` along the axis, distal to proximal: (heights t, non-empty sections).

    All heights in one pass (:func:`plane_sections`); each section's segments
    are labelled by closed curve.
    """
    t = np.arange(axis.t_distal + 0.5 * step_mm, axis.t_proximal, step_mm)
    seg, plane, edge_keys = plane_sections(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64),
                                           axis.origin, axis.direction, t)
    loop = curve_labels(edge_keys)
    lengths = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    bounds = np.searchsorted(plane, np.arange(len(t) + 1))
    out = []
    for k in np.flatnonzero(np.diff(bounds)):  # one iteration per section, vectorised inside
        rows = slice(bounds[k], bounds[k + 1])
        _, labels = np.unique(loop[rows], return_inverse=True)
        out.append(Section(int(k), float(t[k]), seg[rows], labels, lengths[rows],
                           np.bincount(labels, lengths[rows])))
    return t, out


def plane_sections(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray, normal: np.ndarray,
                   heights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mesh cut by the parallel planes ``(p - origin) . normal = h`` for every ``h`` in ``heights``
    (ascending), all planes in one vectorised pass.

    A vertex counts as above a plane when strictly above it, so every crossed
    face gives one segment between the points where two of its edges cross,
    and a vertex lying on a plane is no special case. Returns the (n, 2, 3)
    segments sorted by plane, the (n,) plane index of each, and (n, 2) keys
    of their end points (edge and plane: the two faces of an edge give their
    common point the same key, which links the segments into curves).
    """
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    heights = np.asarray(heights, float)
    h = (vertices - np.asarray(origin, float)) @ normal
    hf = h[faces]
    # Plane k crosses a face when some corner is above it and some is not: min <= t_k < max.
    first = np.searchsorted(heights, hf.min(axis=1), side="left")
    count = np.searchsorted(heights, hf.max(axis=1), side="left") - first
    face = np.repeat(np.arange(len(faces)), count)
    start = np.cumsum(count) - count
    plane = first[face] + np.arange(len(face)) - start[face]
    order = np.argsort(plane, kind="stable")
    face, plane = face[order], plane[order]
    above = hf[face] > heights[plane][:, None]
    # The two edges (corner i -> corner i+1) whose ends lie on both sides, per crossed face.
    crossing = above != np.roll(above, -1, axis=1)
    row, corner = np.nonzero(crossing)
    a = faces[face[row], corner]
    b = faces[face[row], (corner + 1) % 3]
    lo, hi = np.minimum(a, b), np.maximum(a, b)  # each edge the same way round from both its faces
    s = (heights[plane[row]] - h[lo]) / (h[hi] - h[lo])
    points = vertices[lo] + s[:, None] * (vertices[hi] - vertices[lo])
    keys = (lo * len(vertices) + hi) * len(heights) + plane[row]
    return points.reshape(-1, 2, 3), plane, keys.reshape(-1, 2)


def curve_labels(edge_keys: np.ndarray) -> np.ndarray:
    """The closed curve of each section segment, from its two end points' keys (:func:`plane_sections`)."""
    if len(edge_keys) == 0:
        return np.zeros(0, np.int64)
    _, node = np.unique(edge_keys, return_inverse=True)
    node = node.reshape(-1, 2)
    n_nodes = int(node.max()) + 1
    graph = coo_matrix((np.ones(len(node)), (node[:, 0], node[:, 1])), shape=(n_nodes, n_nodes))
    _, node_label = connected_components(graph, directed=False)
    return node_label[node[:, 0]]


def profile(mesh: trimesh.Trimesh, axis: LimbAxis, step_mm: float = 2.0) -> Profile:
    """Sections every ``step_mm`` along the axis, from distal to proximal end."""
    t, cuts = sections(mesh, axis, step_mm)
    loops = np.zeros(len(t), dtype=int)
    width, depth, perim = np.zeros(len(t)), np.zeros(len(t)), np.zeros(len(t))
    centre = np.zeros((len(t), 3))
    for c in cuts:
        k = c.index
        loops[k] = int(np.count_nonzero(c.loop_length > 1e-6))
        main = c.labels == np.argmax(c.loop_length)
        tuv = axis.coordinates(c.segments[main].reshape(-1, 3))
        width[k], depth[k] = np.ptp(tuv[:, 1]), np.ptp(tuv[:, 2])
        perim[k] = c.loop_length.max()
        mid = c.segments[main].mean(axis=1)
        centre[k] = c.lengths[main] @ mid / c.lengths[main].sum()
    return Profile(t, loops, width, depth, perim, centre)
