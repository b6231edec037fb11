"""Distances from the skin, vectorised: what keeps every part of the splint off the limb.

:class:`SkinDistance` answers signed distance queries (mm, positive outside)
against the skin scan for many points at once (libigl's AABB tree of the
triangles over whole arrays, the sign from libigl's fast winding number:
no per-point Python loop, no OCCT boolean).

:func:`clear_lattice` is the clearance stage: :func:`flip_deep_bars` swaps a
bar that cuts deep into the skin (across a narrow ridge, round a thin edge)
for the other diagonal of its two triangles where that runs along the skin,
then :func:`lift_nodes` raises nodes until every bar (sampled along its
centreline) and every node sphere clears the skin by the wanted distance: a
straight bar between two nodes on a convex offset surface cuts a chord
towards the skin (its sagitta, L^2 / 8R), and a node sphere wider than the
bars reaches below them.

:func:`lattice_clearance` measures what a set of bars and spheres clears, for
the report: the distance from the skin to a tube is the distance to its
centreline less its radius, so sampling centrelines measures the tube surface.

All lengths mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import igl
import numpy as np
import trimesh

from ..lattice.lattice import Lattice
from ..lattice.measure import triangle_quality
from ..lattice.rim import closed_holes
from ..mesh.scan import fan_caps

#: Points along each bar's centreline where its clearance is measured.
BAR_SAMPLES = 9
#: The offset surface's tolerance (mm): what the splint may come closer than ``clearance_mm``.
OFFSET_TOLERANCE_MM = 0.3
#: Nodes are lifted until everything clears ``clearance_mm`` less this (mm), within the tolerance.
LIFT_SLACK_MM = 0.2
#: Largest move of a node in one round of :func:`lift_nodes` (mm): the skin is measured again between.
LIFT_STEP_MM = 2.0


class SkinDistance:
    """Signed distance to a skin (mm, positive outside), for many points at once.

    The distance is libigl's (an AABB tree of the triangles, built once, and
    the exact closest point on them), evaluated over whole arrays of points in
    C++. With ``near`` (points, mm) only the skin within
    ``margin_mm`` of their bounding box is kept for it, which is all the
    splint can come close to. The sign is the generalised winding number's
    (libigl's fast winding number of the whole skin, its open cuts capped by
    fans): inside where it is above one half. The sign from the closest
    face's normal is wrong in the pockets of a folded or
    self-intersecting scan (a photogrammetry foot's toes: points 6 mm out
    taken 6 mm in), and a point on its wrong side makes the lift chase it.
    """

    def __init__(self, skin: trimesh.Trimesh, near: np.ndarray | None = None, margin_mm: float = 25.0):
        faces = np.asarray(skin.faces, np.int64)
        closed = skin if skin.is_watertight else fan_caps(skin)[0]
        self._winding = igl.FastWindingNumberBVH()
        self._winding.init(np.ascontiguousarray(closed.vertices, dtype=np.float64),
                           np.ascontiguousarray(closed.faces, dtype=np.int64), 2)
        # What the winding number sees besides the distance's faces (see distance_along): the caps,
        # each within a ball round its apex, and the faces left out below, beyond a box.
        cap = np.asarray(closed.faces)[len(faces):]
        cv = np.asarray(closed.vertices, float)
        apex = np.unique(cap[:, 2]) if len(cap) else np.zeros(0, np.int64)
        reach = np.zeros(len(apex))
        if len(cap):
            spread = np.linalg.norm(cv[cap] - cv[cap[:, 2]][:, None, :], axis=2).max(axis=1)
            np.maximum.at(reach, np.searchsorted(apex, cap[:, 2]), spread)
        self._caps = (cv[apex], reach)
        self._box = None
        # A closed surface (every edge met as often in each direction) has a winding number that is
        # constant off it; only then may a point take its neighbour's sign.
        self._chains = _closed_chain(np.asarray(closed.faces, np.int64), len(cv))
        if near is not None and len(near):
            tri = np.asarray(skin.triangles, float)
            lo, hi = np.min(near, axis=0) - margin_mm, np.max(near, axis=0) + margin_mm
            keep = np.all((tri.max(axis=1) >= lo) & (tri.min(axis=1) <= hi), axis=1)
            if keep.any():
                faces = faces[keep]
                if not keep.all():
                    self._box = (lo, hi)
        self._vertices = np.ascontiguousarray(skin.vertices, dtype=np.float64)
        self._faces = np.ascontiguousarray(faces)
        self._tree = igl.AABB()
        self._tree.init(self._vertices, self._faces)

    @classmethod
    def of(cls, skin: trimesh.Trimesh, near: np.ndarray | None = None, margin_mm: float = 25.0) -> "SkinDistance":
        return cls(skin, near, margin_mm)

    def _unsigned(self, p: np.ndarray) -> np.ndarray:
        return np.sqrt(self._tree.squared_distance(self._vertices, self._faces, p)[0])

    def _sign(self, p: np.ndarray) -> np.ndarray:
        """-1 inside the skin (winding number above one half, either winding), +1 outside."""
        return np.where(np.abs(self._winding.winding_number(p)) > 0.5, -1.0, 1.0)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (mm) of each point, positive outside."""
        p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        if not len(p):
            return np.zeros(0)
        return self._sign(p) * self._unsigned(p)

    def _free_radius(self, p: np.ndarray, unsigned: np.ndarray) -> np.ndarray:
        """(n,) a radius round each point (mm) that no face of the winding number's mesh enters: its
        distance to the skin's kept faces, the caps' balls, and the box beyond which faces were left out."""
        if not self._chains:
            return np.full(len(p), -np.inf)
        r = unsigned.copy()
        centres, reach = self._caps
        for c, rc in zip(centres, reach):
            np.minimum(r, np.linalg.norm(p - c, axis=1) - rc, out=r)
        if self._box is not None:
            lo, hi = self._box
            np.minimum(r, np.minimum(p - lo, hi - p).min(axis=1), out=r)
        return r

    def distance_along(self, points: np.ndarray, before: np.ndarray | None = None,
                       before_of: np.ndarray | None = None) -> np.ndarray:
        """(k, s) signed distance (mm) of points along k polylines ((k, s, 3): bar centreline samples),
        the same as :meth:`distance` of them all.

        The winding number is evaluated only where a polyline may have crossed the skin: a point
        takes the sign of the one before it when either lies within the other's free ball (a ball
        round a point that no face of the winding number's mesh enters, :meth:`_free_radius`), as
        the segment between them then crosses no face; along a bar clear of the skin that is its
        first sample only. With ``before`` ((u, 3) points) and ``before_of`` ((k,) index into them),
        polyline ``i`` starts from ``before[before_of[i]]`` so (trial moves of a bar's end: one
        winding number for all the trials from one end).
        """
        pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64))
        k, s = pts.shape[:2]
        if not k * s:
            return np.zeros((k, s))
        flat = pts.reshape(-1, 3)
        d = self._unsigned(flat)
        free = self._free_radius(flat, d).reshape(k, s)
        step = np.linalg.norm(np.diff(pts, axis=1), axis=2)
        start = np.ones((k, s), bool)
        start[:, 1:] = ~(np.maximum(free[:, :-1], free[:, 1:]) > step * (1 + 1e-9) + 1e-9)
        start = start.reshape(-1)
        first = np.flatnonzero(start)  # where each run of one sign starts
        inherit = np.zeros(len(first), bool)
        if before is not None and len(before):
            b = np.ascontiguousarray(np.asarray(before, dtype=np.float64).reshape(-1, 3))
            of = np.asarray(before_of, np.int64)
            b_free = self._free_radius(b, self._unsigned(b))
            gap = np.linalg.norm(pts[:, 0] - b[of], axis=1)
            linked = np.maximum(b_free[of], free[:, 0]) > gap * (1 + 1e-9) + 1e-9
            inherit = (first % s == 0) & linked[first // s]
        sign = np.empty(len(first))
        if inherit.any():
            used, back = np.unique(of[first[inherit] // s], return_inverse=True)
            sign[inherit] = self._sign(np.ascontiguousarray(b[used]))[back.reshape(-1)]
        sign[~inherit] = self._sign(np.ascontiguousarray(flat[first[~inherit]]))
        return (sign[np.cumsum(start) - 1] * d).reshape(k, s)

    def query(self, points: np.ndarray, step_mm: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
        """(signed distance (n,), unit outward direction (n, 3)) of each point.

        The direction is the distance's gradient (forward differences of
        ``step_mm``, the points' own sign kept): moving a point along it by
        ``t`` changes its distance by about ``t``.
        """
        p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        if not len(p):
            return np.zeros(0), np.zeros((0, 3))
        sign = self._sign(p)
        d = sign * self._unsigned(p)
        shifted = np.ascontiguousarray((p[:, None, :] + step_mm * np.eye(3)[None]).reshape(-1, 3))
        grad = (sign[:, None] * self._unsigned(shifted).reshape(-1, 3) - d[:, None]) / step_mm
        norm = np.linalg.norm(grad, axis=1, keepdims=True)
        return d, np.where(norm > 1e-9, grad / np.maximum(norm, 1e-300), 0.0)


def _closed_chain(faces: np.ndarray, n: int) -> bool:
    """Whether every edge of ``faces`` (over ``n`` vertices) is used as often in each direction."""
    a, b = faces.ravel(), np.roll(faces, -1, axis=1).ravel()
    return bool(np.array_equal(np.sort(a * n + b), np.sort(b * n + a)))


def bar_samples(a: np.ndarray, b: np.ndarray, samples: int = BAR_SAMPLES) -> np.ndarray:
    """(k, samples, 3) points evenly along each segment a[k] -> b[k], ends included."""
    t = np.linspace(0.0, 1.0, samples)
    return a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]


def lattice_clearance(skin: SkinDistance, nodes: np.ndarray, edges: np.ndarray, bar_radius: np.ndarray | float,
                      node_radius: np.ndarray | float, samples: int = BAR_SAMPLES) -> dict:
    """How far the bars' and node spheres' surfaces are outside the skin (mm).

    Returns ``{"bars": min, "nodes": min, "bar_per_edge": (k,), "node_per_node": (n,)}``;
    a negative value is a depth inside the skin.
    """
    nodes = np.asarray(nodes, float)
    edges = np.asarray(edges, np.int64)
    br = np.broadcast_to(np.asarray(bar_radius, float), (len(edges),))
    nr = np.broadcast_to(np.asarray(node_radius, float), (len(nodes),))
    pts = bar_samples(nodes[edges[:, 0]], nodes[edges[:, 1]], samples)
    per_edge = skin.distance_along(pts).min(axis=1) - br
    per_node = skin.distance(nodes) - nr
    return {"bars": float(per_edge.min()) if len(per_edge) else float("inf"),
            "nodes": float(per_node.min()) if len(per_node) else float("inf"),
            "bar_per_edge": per_edge, "node_per_node": per_node}


@dataclass(frozen=True)
class Lift:
    """What :func:`lift_nodes` did (mm): nodes moved, the largest and mean lift, rounds run,
    and the clearances before and after (bars' and spheres' surfaces from the skin)."""

    lifted_nodes: int
    max_lift_mm: float
    mean_lift_mm: float
    rounds: int
    before_mm: float
    after_mm: float
    target_mm: float

    def as_dict(self) -> dict:
        return {"lifted_nodes": self.lifted_nodes, "max_lift_mm": round(self.max_lift_mm, 4),
                "mean_lift_mm": round(self.mean_lift_mm, 4), "rounds": self.rounds,
                "clearance_before_mm": round(self.before_mm, 4), "clearance_after_mm": round(self.after_mm, 4),
                "target_mm": round(self.target_mm, 4)}


#: Passes of the per-node projection onto its demands (see :func:`_combine_demands`).
DEMAND_PASSES = 4


def _combine_demands(n: int, node: np.ndarray, direction: np.ndarray, amount: np.ndarray) -> np.ndarray:
    """(n, 3) moves: for each node the short move ``m`` with ``m . direction_i >= amount_i`` for every
    demand ``i`` on it (unit directions), by cyclic projection onto those half-spaces (vectorised over
    the nodes; the loop runs over a node's demands, a handful)."""
    move = np.zeros((n, 3))
    if not len(node):
        return move
    order = np.lexsort((-amount, node))
    node, direction, amount = node[order], direction[order], amount[order]
    first = np.r_[0, np.flatnonzero(np.diff(node)) + 1]
    rank = np.arange(len(node)) - np.repeat(first, np.diff(np.r_[first, len(node)]))
    width = int(rank.max()) + 1
    dirs = np.zeros((n, width, 3))
    amounts = np.zeros((n, width))
    dirs[node, rank] = direction
    amounts[node, rank] = amount
    for _ in range(DEMAND_PASSES):
        for j in range(width):
            deficit = amounts[:, j] - np.einsum("ij,ij->i", move, dirs[:, j])
            move += np.maximum(deficit, 0.0)[:, None] * dirs[:, j]
    # Demands in nearly opposite directions cannot all be met: no move longer than the largest demand.
    size = np.linalg.norm(move, axis=1)
    most = amounts.max(axis=1)
    return move * np.where(size > most, most / np.maximum(size, 1e-12), 1.0)[:, None]


def _bar_distances(skin: SkinDistance, nodes: np.ndarray, edges: np.ndarray, bar_radius: np.ndarray,
                   samples: int) -> tuple[np.ndarray, np.ndarray]:
    """((k, samples) clearance of each bar's surface at its centreline samples, (k, samples, 3) the samples)."""
    pts = bar_samples(nodes[edges[:, 0]], nodes[edges[:, 1]], samples)
    return skin.distance_along(pts) - bar_radius[:, None], pts


#: Directions round a bar (perpendicular to it) tried by :func:`_bar_directions`, besides the two it starts from.
SEARCH_DIRECTIONS = 8


def _bar_directions(skin: SkinDistance, nodes: np.ndarray, edges: np.ndarray, bar_radius: np.ndarray,
                    normal: np.ndarray, deep_dir: np.ndarray, trial_mm: np.ndarray,
                    samples: int, now: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """((b, 3) unit direction to move each bar's two ends along, (b,) its gain: mm the bar's clearance
    rises per mm moved, 0.3-1).

    Tried for each bar: the bisector of its ends' outward directions (over a narrow ridge of skin it
    points over the top, where the ends' own directions point apart), the distance's gradient at its
    deepest point, and :data:`SEARCH_DIRECTIONS` directions square to the bar that take neither end
    into the skin (round the thin edge of a scan, a photogrammetry foot's toes, where a bar between
    its two faces runs through it and the bisector vanishes). Each moves both ends by ``trial_mm``
    and the direction whose bar then clears the skin most is kept (vectorised over bars and
    directions).
    """
    b = len(edges)
    a_n, b_n = normal[edges[:, 0]], normal[edges[:, 1]]
    axis = nodes[edges[:, 1]] - nodes[edges[:, 0]]
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    helper = np.where(np.abs(axis[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(axis, u)
    ang = 2 * np.pi * np.arange(SEARCH_DIRECTIONS) / SEARCH_DIRECTIONS
    ring = np.cos(ang)[None, :, None] * u[:, None] + np.sin(ang)[None, :, None] * w[:, None]  # (b, S, 3)
    bisector = a_n + b_n
    cands = np.concatenate([bisector[:, None], deep_dir[:, None], ring], axis=1)
    cands /= np.maximum(np.linalg.norm(cands, axis=2, keepdims=True), 1e-12)
    # Neither end into the skin (the bisector and gradient always pass when they exist).
    valid = (np.einsum("bkj,bj->bk", cands, a_n) >= -1e-9) & (np.einsum("bkj,bj->bk", cands, b_n) >= -1e-9)
    valid[:, 0] &= np.linalg.norm(bisector, axis=1) > 0.2
    k = cands.shape[1]
    moved = nodes[edges][:, None, :, :] + trial_mm[:, None, None, None] * cands[:, :, None, :]  # (b, k, 2, 3)
    flat = moved.reshape(-1, 2, 3)
    # Each trial bar from its end's place before the move (one winding number per end, not per trial).
    d = skin.distance_along(bar_samples(flat[:, 0], flat[:, 1], samples), before=nodes[edges[:, 0]],
                            before_of=np.repeat(np.arange(b), k)) - np.repeat(bar_radius, k)[:, None]
    score = np.where(valid, d.min(axis=1).reshape(b, k), -np.inf)
    best = np.argmax(score, axis=1)
    if now is None:
        now = _bar_distances(skin, nodes, edges, bar_radius, samples)[0].min(axis=1)
    gain = np.clip((score[np.arange(b), best] - now) / np.maximum(trial_mm, 1e-9), 0.3, 1.0)
    return cands[np.arange(b), best], gain


#: Times a node's move is halved in one round of :func:`lift_nodes` when it takes a bar or sphere nearer the skin.
BACKTRACK = 3


def lift_nodes(nodes: np.ndarray, edges: np.ndarray, skin: SkinDistance, bar_radius_mm: np.ndarray | float,
               node_radius_mm: np.ndarray | float, clearance_mm: float, *, slack_mm: float = LIFT_SLACK_MM,
               max_rounds: int = 40, step_mm: float = LIFT_STEP_MM,
               samples: int = BAR_SAMPLES) -> tuple[np.ndarray, Lift]:
    """Nodes moved outwards until every bar and node sphere clears the skin by ``clearance_mm - slack_mm``.

    Each round measures the bars along their centrelines (``samples`` points)
    and the spheres (only those whose nodes moved, after the first). A sphere
    short of the target asks its node to move by the shortfall along the
    skin's outward direction there. A bar short of it asks both its ends to
    move along the bisector of their outward directions, so much that its
    deepest point rises by the shortfall (an end ``t`` along the bar from the
    deepest point's far side takes ``(1 - t) / ((1 - t)^2 + t^2)`` of it, over
    the bisector's component along the distance's gradient there): where a
    bar crosses a narrow ridge of the skin (a heel, the edge of a foot) its
    ends lie on the ridge's flanks, whose own outward directions point apart
    and would only spread them, while their bisector points over the top,
    and it never takes an end into the skin. Each node moves by the shortest
    vector meeting its demands (plus 0.02 mm), at most ``step_mm`` a round; a
    move that takes one of its bars or its sphere nearer the skin below the
    target is halved (up to :data:`BACKTRACK` times, then dropped), so a
    tangle of thin skin (a photogrammetry scan's toes) cannot send a node
    away. Nodes that already clear stay where they are. Returns the new nodes
    and a :class:`Lift`.
    """
    nodes = np.array(nodes, float, copy=True)
    edges = np.asarray(edges, np.int64)
    n, k = len(nodes), len(edges)
    br = np.ascontiguousarray(np.broadcast_to(np.asarray(bar_radius_mm, float), (k,)))
    nr = np.ascontiguousarray(np.broadcast_to(np.asarray(node_radius_mm, float), (n,)))
    start = nodes.copy()
    target = clearance_mm - slack_mm
    t = np.linspace(0.0, 1.0, samples)
    share = np.stack([(1 - t), t], axis=1) / ((1 - t) ** 2 + t ** 2)[:, None]  # (samples, 2) per end
    bar_d, pts = _bar_distances(skin, nodes, edges, br, samples)
    node_d = skin.distance(nodes) - nr
    before = min(float(bar_d.min(initial=np.inf)), float(node_d.min(initial=np.inf)))
    rounds = 0
    for rounds in range(1, max_rounds + 1):
        worst = np.argmin(bar_d, axis=1) if k else np.zeros(0, np.int64)
        bar_low = bar_d[np.arange(k), worst]
        bars, low = np.flatnonzero(target - bar_low > 1e-3), np.flatnonzero(target - node_d > 1e-3)
        if not len(bars) and not len(low):
            break
        ends_at = np.unique(np.concatenate([edges[bars].ravel(), low]))
        normal = np.zeros((n, 3))
        normal[ends_at] = skin.query(nodes[ends_at])[1]
        _, deep_dir = skin.query(pts[bars, worst[bars]])
        bar_dir, gain = _bar_directions(skin, nodes, edges[bars], br[bars], normal, deep_dir,
                                        np.minimum(target - bar_low[bars] + 0.02, step_mm), samples,
                                        now=bar_low[bars])
        ends = share[worst[bars]] * ((target - bar_low[bars]) / gain + 0.02)[:, None]  # (b, 2)
        move = _combine_demands(
            n, np.concatenate([low, edges[bars, 0], edges[bars, 1]]),
            np.concatenate([normal[low], bar_dir, bar_dir]),
            np.concatenate([target - node_d[low] + 0.02, ends[:, 0], ends[:, 1]]))
        size = np.linalg.norm(move, axis=1)
        move *= np.where(size > step_mm, step_mm / np.maximum(size, 1e-12), 1.0)[:, None]
        # Backtracking: what got nearer the skin (and below the target) halves its nodes' moves.
        star = node_d.copy()
        np.minimum.at(star, edges.ravel(), np.repeat(bar_d.min(axis=1), 2))
        for halving in range(BACKTRACK + 8):
            moving = np.linalg.norm(move, axis=1) > 0
            if not moving.any():
                break
            trial = nodes + move
            touched = np.flatnonzero(moving[edges].any(axis=1))
            new_bar, new_pts = _bar_distances(skin, trial, edges[touched], br[touched], samples)
            mv = np.flatnonzero(moving)
            new_node = skin.distance(trial[mv]) - nr[mv]
            # Nothing may come nearer the skin than the worst of its neighbourhood was (the stars, a
            # node's sphere and bars, of its ends), below the target: a bar may give a little where its
            # neighbour gains more, and the lowest clearance never falls.
            bar_worse = new_bar.min(axis=1) < np.minimum(np.minimum(star[edges[touched, 0]], star[edges[touched, 1]]),
                                                         target) - 1e-6
            node_worse = new_node < np.minimum(star[mv], target) - 1e-6
            if not bar_worse.any() and not node_worse.any():
                break
            blame = np.zeros(n, bool)
            blame[edges[touched[bar_worse]].ravel()] = True
            blame[mv[node_worse]] = True
            blame &= moving
            move[blame] *= 0.5 if halving < BACKTRACK else 0.0
        else:
            move[:] = 0.0  # dropping moves kept making some other bar worse: none this round
        moving = np.linalg.norm(move, axis=1) > 0
        if not moving.any():
            break
        nodes += move
        touched = np.flatnonzero(moving[edges].any(axis=1))
        bar_d[touched], pts[touched] = _bar_distances(skin, nodes, edges[touched], br[touched], samples)
        node_d[moving] = skin.distance(nodes[moving]) - nr[moving]
    c = lattice_clearance(skin, nodes, edges, br, nr, samples)
    lift = np.linalg.norm(nodes - start, axis=1)
    moved = lift > 0
    return nodes, Lift(int(moved.sum()), float(lift.max()) if len(lift) else 0.0,
                       float(lift[moved].mean()) if moved.any() else 0.0, rounds,
                       before, min(c["bars"], c["nodes"]), target)


#: A bar whose deepest centreline point is this far (mm) short of the target is flipped when that helps.
FLIP_SHORTFALL_MM = 3.0
#: ... and only when both new triangles keep at least this quality (2 inradius / circumradius).
FLIP_MIN_QUALITY = 0.4
#: ... and at least this share of the quality the two old triangles had.
FLIP_KEEP_QUALITY = 0.75
#: Passes of :func:`flip_deep_bars` (each flips bars that share no triangle).
FLIP_PASSES = 4


def _edge_keys(edges: np.ndarray, big: int) -> np.ndarray:
    e = np.sort(np.asarray(edges, np.int64), axis=1)
    return e[:, 0] * big + e[:, 1]


def _radii_on(edges: np.ndarray, known_keys: np.ndarray, known_radii: np.ndarray, big: int,
              default: float) -> np.ndarray:
    """Radius per edge from (key, radius) pairs, ``default`` for edges not among them."""
    order = np.argsort(known_keys)
    keys, radii = known_keys[order], known_radii[order]
    q = _edge_keys(edges, big)
    at = np.clip(np.searchsorted(keys, q), 0, len(keys) - 1)
    return np.where(keys[at] == q, radii[at], default)


def flip_deep_bars(lattice: Lattice, bar_radius: np.ndarray | float, skin: SkinDistance, clearance_mm: float,
                   *, slack_mm: float = LIFT_SLACK_MM, samples: int = BAR_SAMPLES) -> tuple[Lattice, np.ndarray, int]:
    """Inner bars that cut into the skin swapped for the other diagonal of their two triangles.

    A straight bar between nodes on the offset surface can cut deep into the
    skin where the lattice's triangles fold over a narrow ridge (a heel, the
    edge of a foot) or round the thin edge of a scan (a photogrammetry foot's
    toes): there the bar joining the two nodes on the ridge's flanks, or on the
    two faces of the thin edge, runs through it, while the other diagonal of its
    two triangles runs along it. Lifting the ends clear would lift them the
    chord's depth off the skin and fold the triangles round them until their
    holes close. A bar :data:`FLIP_SHORTFALL_MM` or more short of ``clearance_mm
    - slack_mm`` is flipped when the other diagonal clears the skin better, is
    no bar yet, both new triangles keep a quality of :data:`FLIP_MIN_QUALITY`
    and an open hole (their bars, radii ``bar_radius`` per edge, the new one the
    smallest inner radius, do not fill them) and face the same way as the old
    ones (up to :data:`FLIP_PASSES` passes; rim bars stay). Returns the
    lattice, the bar radii per edge of the new lattice and the number of flips.
    """
    v = lattice.vertices
    n = len(v)
    big = n + 1
    e0 = lattice.edges
    radii = np.array(np.broadcast_to(np.asarray(bar_radius, float), (len(e0),)), float)
    known_keys, known_radii = _edge_keys(e0, big), radii.copy()
    faces = lattice.faces.copy()
    target = clearance_mm - slack_mm
    flips = 0
    inner = None
    for _ in range(FLIP_PASSES):
        current = Lattice(v, faces, lattice.bar_radius_mm, lattice.surface)
        e = current.edges
        r = _radii_on(e, known_keys, known_radii, big, float("nan"))
        directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        which = np.searchsorted(_edge_keys(e, big), _edge_keys(directed, big))
        count = np.bincount(which, minlength=len(e))
        if inner is None:
            inner = float(np.nanmin(r[count == 2])) if np.any(count == 2) else float(np.nanmin(r))
        d, _ = _bar_distances(skin, v, e, r, samples)
        low = d.min(axis=1)
        cand = np.flatnonzero((target - low >= FLIP_SHORTFALL_MM) & (count == 2))
        if not len(cand):
            break
        # The two faces of each candidate and, in each, the corner opposite the bar.
        slot = np.flatnonzero(np.isin(which, cand))
        slot = slot[np.lexsort((slot, which[slot]))]
        pair = slot.reshape(-1, 2)  # (m, 2) directed-edge slots, per candidate bar in sorted order
        bars = which[pair[:, 0]]
        f0, f1 = pair[:, 0] // 3, pair[:, 1] // 3
        x, y = directed[pair[:, 0], 0], directed[pair[:, 0], 1]  # f0 reads (c, x, y)
        c = faces[f0, (pair[:, 0] % 3 + 2) % 3]
        dd = faces[f1, (pair[:, 1] % 3 + 2) % 3]
        new_a = np.stack([c, x, dd], axis=1)
        new_b = np.stack([c, dd, y], axis=1)
        # The other diagonal: how deep it cuts, whether it is a bar already.
        ok = (c != dd) & ~np.isin(_edge_keys(np.stack([c, dd], 1), big), _edge_keys(e, big))
        nd, _ = _bar_distances(skin, v, np.stack([c, dd], 1), np.full(len(c), inner), samples)
        ok &= nd.min(axis=1) > low[bars] + 0.25
        quality = np.minimum(triangle_quality(v, new_a), triangle_quality(v, new_b))
        was = np.minimum(triangle_quality(v, faces[f0]), triangle_quality(v, faces[f1]))
        ok &= quality >= np.maximum(FLIP_MIN_QUALITY, FLIP_KEEP_QUALITY * was)
        old_n = np.cross(v[y] - v[x], v[c] - v[x]) + np.cross(v[x] - v[y], v[dd] - v[y])
        for tri in (new_a, new_b):
            nn = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
            ok &= np.einsum("ij,ij->i", nn, old_n) > 0
            side = np.stack([np.linalg.norm(v[tri[:, (i + 1) % 3]] - v[tri[:, i]], axis=1) for i in range(3)], 1)
            edge_r = np.stack([_radii_on(tri[:, [i, (i + 1) % 3]], known_keys, known_radii, big, inner)
                               for i in range(3)], 1)
            ok &= (side * edge_r).sum(axis=1) < np.linalg.norm(nn, axis=1)
        done = np.zeros(len(faces), bool)
        changed = 0
        for j in np.flatnonzero(ok)[np.argsort(low[bars[ok]], kind="stable")]:
            if done[f0[j]] or done[f1[j]]:
                continue
            faces[f0[j]], faces[f1[j]] = new_a[j], new_b[j]
            done[[f0[j], f1[j]]] = True
            known_keys = np.r_[known_keys, _edge_keys(np.array([[c[j], dd[j]]]), big)]
            known_radii = np.r_[known_radii, inner]
            changed += 1
        flips += changed
        if not changed:
            break
    out = Lattice(v, faces, lattice.bar_radius_mm, lattice.surface)
    return out, _radii_on(out.edges, known_keys, known_radii, big, inner if inner is not None else 0.0), flips


def lift_lattice(lattice, skin: trimesh.Trimesh, bar_radius_mm: float, node_radius_mm: float,
                 clearance_mm: float):
    """``(Lattice, Lift)``: the lattice with its nodes lifted by :func:`lift_nodes` off ``skin``."""
    sd = SkinDistance.of(skin, lattice.vertices)
    nodes, lift = lift_nodes(lattice.vertices, lattice.edges, sd, bar_radius_mm, node_radius_mm, clearance_mm)
    return Lattice(nodes, lattice.faces, lattice.bar_radius_mm, lattice.surface), lift


@dataclass(frozen=True)
class Clearance:
    """The clearance stage's result: the lattice, its bar radii per edge and node radii (mm), and facts."""

    lattice: Lattice
    bar_radii: np.ndarray
    node_radii: np.ndarray
    lift: Lift
    flips: int
    facts: dict


def clear_lattice(lattice: Lattice, skin: trimesh.Trimesh, bar_radius_mm: np.ndarray | float,
                  node_radius_mm: np.ndarray | float, clearance_mm: float) -> Clearance:
    """The lattice kept off the skin: deep bars flipped (:func:`flip_deep_bars`), then nodes lifted
    (:func:`lift_nodes`); the facts count both and measure the final lattice (closed holes with its
    own bar radii, triangle quality) against the lattice it was given."""
    sd = SkinDistance.of(skin, lattice.vertices)
    k = len(lattice.edges)
    radii = np.array(np.broadcast_to(np.asarray(bar_radius_mm, float), (k,)), float)
    node_r = np.array(np.broadcast_to(np.asarray(node_radius_mm, float), (len(lattice.vertices),)), float)
    flipped, radii_f, flips = flip_deep_bars(lattice, radii, sd, clearance_mm)
    nodes, lift = lift_nodes(flipped.vertices, flipped.edges, sd, radii_f, node_r, clearance_mm)
    out = Lattice(nodes, flipped.faces, lattice.bar_radius_mm, lattice.surface)
    facts = {**lift.as_dict(), "flipped_bars": flips,
             "closed_holes_before": closed_holes(lattice, radii), "closed_holes_after": closed_holes(out, radii_f),
             "q_min_before": round(float(triangle_quality(lattice.vertices, lattice.faces).min()), 4),
             "q_min_after": round(float(triangle_quality(out.vertices, out.faces).min()), 4)}
    return Clearance(out, radii_f, node_r, lift, flips, facts)
