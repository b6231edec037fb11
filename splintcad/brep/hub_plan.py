"""Planning the node hubs: where each bar is cut, which cuts tilt, which nodes must be built together.

Every bar is cut once, where its cross-section disk is clear of everything else
(its midpoint when that is clear, :func:`plan_cuts`); where no perpendicular
disk is clear of both ends, a tilted plane between the two ends' envelopes
(:func:`plan_tilted_cuts`); nodes whose pieces would touch anywhere but at a
shared cut disk form one cluster (:func:`plan_clusters`, exact capsule
distances plus ``CLEARANCE_MM``). ``docs/brep.md`` explains the terms;
``bench/cluster_plan.py`` prints the plan's figures for the wrist lattices.
Lengths in mm, angles in radians.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .bars import BarSet, bar_trims
from .hub_faces import NotDirect, bumps, envelope_value

CLEARANCE_MM = 0.05
"""Halves of different clusters must stay this far apart (beyond their radii)."""


def bar_frames(bars: BarSet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unit directions p->q, seam directions, lengths) of every bar."""
    e = bars.edges
    d = bars.nodes[e[:, 1]] - bars.nodes[e[:, 0]]
    length = np.linalg.norm(d, axis=1)
    d /= length[:, None]
    ref = np.where(np.abs(d[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    seam = np.cross(d, ref)
    return d, seam / np.linalg.norm(seam, axis=1)[:, None], length


def envelope_reach(bars: BarSet, clearance_mm: float = CLEARANCE_MM) -> np.ndarray:
    """(k, 2) how far (mm, from the node centre) the node's sphere and its other bars reach along each
    bar from its first and its second node, plus ``clearance_mm``: the bar's cross-section disk
    is clear of them beyond that.

    The disk (radius r_k) must be clear of the node sphere (distance > R) and
    of every other bar at the node. A bar of radius r_l at angle theta to bar
    k, from the same node, meets the plane of k's disk at t tan(theta) from its
    centre; the two are clear when t > (r_l + r_k cos(theta)) / sin(theta)
    (theta < 90 deg), or t > r_l (theta >= 90 deg), and beyond that point the
    two cylinders do not meet at all.
    """
    e, n = bars.edges, len(bars.nodes)
    d, _, length = bar_frames(bars)
    rb = bars.bar_radius
    # Every (bar k, other bar l) pair at a shared node, as directions out of that node.
    ends = np.concatenate([np.stack([np.arange(len(e)), np.zeros(len(e), int)], 1),
                           np.stack([np.arange(len(e)), np.ones(len(e), int)], 1)])
    node = e[ends[:, 0], ends[:, 1]]
    out = np.where(ends[:, 1:] == 0, d[ends[:, 0]], -d[ends[:, 0]])
    order = np.argsort(node, kind="stable")
    cnt = np.bincount(node, minlength=n)
    group_start = np.cumsum(cnt) - cnt  # where each node's bar-ends start in `order`
    xs = np.repeat(np.arange(len(node)), cnt[node])
    offs = np.arange(len(xs)) - np.repeat(np.cumsum(cnt[node]) - cnt[node], cnt[node])
    ys = order[group_start[node[xs]] + offs]
    keep = xs != ys
    xs, ys = xs[keep], ys[keep]
    cos = np.clip(np.einsum("ij,ij->i", out[xs], out[ys]), -1.0, 1.0)
    sin = np.sqrt(1.0 - cos ** 2)
    rk, rl = rb[ends[xs, 0]], rb[ends[ys, 0]]
    with np.errstate(divide="ignore"):
        need = np.where(cos > 0, (rl + rk * cos) / np.maximum(sin, 1e-12), rl)
    # Clear distance from each bar-end's node: the sphere and every other bar there.
    clear = bars.node_radius[node] + clearance_mm
    np.maximum.at(clear, xs, need + clearance_mm)
    return np.stack([clear[: len(e)], clear[len(e):]], axis=1)


def plan_cuts(bars: BarSet, clearance_mm: float = CLEARANCE_MM) -> np.ndarray:
    """(k,) where to cut every bar, mm from its first node; NaN where no place is clear.

    The cut disk must lie beyond both nodes' :func:`envelope_reach`. The
    midpoint is used when it is clear, else the middle of the clear stretch.
    """
    reach = envelope_reach(bars, clearance_mm)
    length = bar_frames(bars)[2]
    lo, hi = reach[:, 0], length - reach[:, 1]
    mid = 0.5 * length
    cut = np.where((lo <= mid) & (mid <= hi), mid, 0.5 * (lo + hi))
    return np.where(lo < hi, cut, np.nan)


MAX_TILT = 1.0
"""Steepest tilted cut (tangent of its angle from perpendicular to the bar): 45 degrees."""

_TILT_ANGLES = np.linspace(0.0, 2.0 * np.pi, 180, endpoint=False)


def bar_envelope(bars: BarSet, k: int, node: int, u: np.ndarray, frames=None) -> np.ndarray:
    """How far (mm from ``node`` along bar k) its sphere and other bars reach on bar k's cylinder at
    angles u (from the bar's seam), as :mod:`splintcad.brep.hub_faces` builds it; raises NotDirect where
    hub_faces cannot build the node (bars of different radii, parallel bars). ``frames``: the
    bars' (directions, seams), if already at hand."""
    d, seam = bar_frames(bars)[:2] if frames is None else frames
    ks = np.nonzero((bars.edges == node).any(axis=1))[0]
    if np.ptp(bars.bar_radius[ks]) > 0:
        raise NotDirect("the node's bars differ in radius")
    sign = np.where(bars.edges[ks, 0] == node, 1.0, -1.0)
    r, big_r = float(bars.bar_radius[k]), float(bars.node_radius[node])
    c, uj = bumps(sign[:, None] * d[ks], seam[ks], np.cross(d[ks], seam[ks]), r)
    row = int(np.nonzero(ks == k)[0][0])
    return envelope_value(u, np.sqrt(max(big_r ** 2 - r ** 2, 0.0)), c[row], uj[row]).max(axis=1)


def _best_tilt(lo: np.ndarray, hi: np.ndarray, bound: float, r: float, length: float, near: float,
               far: float) -> tuple[float, float, float, float]:
    """The plane w(u) = v + s cos u + t sin u (|s|, |t| <= bound) between lo(u) and hi(u) with the
    largest least gap m, by a grid over (s, t) refined twice: (v, s, t, m).

    Its disk must also stay clear of the node spheres, which reach past the
    envelopes inside the bar: a plane through the axis at v, tilted by alpha
    (tan alpha = |(s, t)| / r), is v cos(alpha) from the first node and
    (length - v) cos(alpha) from the second, which must be at least ``near``
    and ``far``."""
    cos, sin = np.cos(_TILT_ANGLES), np.sin(_TILT_ANGLES)
    centre, step = np.zeros(2), bound
    for _ in range(3):
        g = np.linspace(-1.0, 1.0, 15) * step
        st = (centre + np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)).clip(-bound, bound)
        w = st[:, :1] * cos + st[:, 1:] * sin  # (grid, angles)
        secant = np.sqrt(1.0 + (st ** 2).sum(axis=1) / r ** 2)  # 1 / cos(alpha)
        floor = np.maximum((lo - w).max(axis=1), near * secant)
        ceiling = np.minimum((hi - w).min(axis=1), length - far * secant)
        best = int(np.argmax(ceiling - floor))
        centre, step = st[best], step / 7.0
    return 0.5 * (floor[best] + ceiling[best]), st[best, 0], st[best, 1], 0.5 * (ceiling[best] - floor[best])


def plan_tilted_cuts(bars: BarSet, cut: np.ndarray,
                     clearance_mm: float = CLEARANCE_MM) -> tuple[np.ndarray, np.ndarray]:
    """Tilted planes for the bars :func:`plan_cuts` could not cut (NaN): ``cut`` with those filled in,
    and (k, 2) tilts (s, t), zero for a perpendicular cut.

    Bar k's cut then meets its cylinder at w(u) = cut + s cos u + t sin u (mm
    from its first node, at angle u from its seam), an ellipse. Often a short
    bar's two envelopes rise on different sides, so a tilted plane clears both
    where no perpendicular one does, and the two nodes need not be fused
    together. The plane keeps the largest least gap to both envelopes (plus
    ``clearance_mm``) at 180 angles (:func:`_best_tilt`); between them a bump
    of height c rises by at most c (pi/180)^2 / 2, 0.0015 mm for c = 10 mm.
    Its tilt is at most ``MAX_TILT`` (|s|, |t| <= r MAX_TILT / sqrt 2).
    """
    cut, tilt = cut.copy(), np.zeros((len(cut), 2))
    d, seam, length = bar_frames(bars)
    for k in np.nonzero(np.isnan(cut))[0].tolist():
        i, j = bars.edges[k]
        try:
            lo = bar_envelope(bars, k, i, _TILT_ANGLES, (d, seam)) + clearance_mm
            hi = length[k] - bar_envelope(bars, k, j, _TILT_ANGLES, (d, seam)) - clearance_mm
        except NotDirect:
            continue
        r = float(bars.bar_radius[k])
        near, far = (float(bars.node_radius[end]) + clearance_mm for end in (i, j))
        v, s, t, margin = _best_tilt(lo, hi, r * MAX_TILT / np.sqrt(2.0), r, float(length[k]), near, far)
        if margin > 0:
            cut[k], tilt[k] = v, (s, t)
    return cut, tilt


def segment_distance(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """(m,) smallest distances between segments p1-q1 and p2-q2 (rows; a segment may be a point),
    after Ericson, Real-Time Collision Detection, 5.1.9."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = np.einsum("ij,ij->i", d1, d1), np.einsum("ij,ij->i", d2, d2)
    b, c, f = np.einsum("ij,ij->i", d1, d2), np.einsum("ij,ij->i", d1, r), np.einsum("ij,ij->i", d2, r)
    tiny = 1e-12
    safe_a, safe_e = np.where(a > tiny, a, 1.0), np.where(e > tiny, e, 1.0)
    den = a * e - b * b
    # General case: s from the lines' closest points (0 for parallel lines), t from s, both clamped.
    s = np.clip((b * f - c * e) / np.where(den > 0, den, 1.0), 0, 1)
    s = np.where(den > tiny * np.maximum(a * e, tiny), s, 0.0)
    t = (b * s + f) / safe_e
    s = np.where(t < 0, np.clip(-c / safe_a, 0, 1), np.where(t > 1, np.clip((b - c) / safe_a, 0, 1), s))
    t = np.clip(t, 0, 1)
    # A point against a segment, and a point against a point.
    s = np.where(e <= tiny, np.clip(-c / safe_a, 0, 1), s)
    t = np.where(e <= tiny, 0.0, t)
    s = np.where(a <= tiny, 0.0, s)
    t = np.where(a <= tiny, np.clip(f / safe_e, 0, 1), t)
    s = np.where((a <= tiny) & (e <= tiny), 0.0, s)
    t = np.where((a <= tiny) & (e <= tiny), 0.0, t)
    return np.linalg.norm(p1 + s[:, None] * d1 - (p2 + t[:, None] * d2), axis=1)


def plan_clusters(bars: BarSet, cut: np.ndarray, clearance_mm: float = CLEARANCE_MM,
                  tilt: np.ndarray | None = None) -> np.ndarray:
    """(n,) cluster label of every node: nodes whose pieces may touch share a label.

    A bar without a clear cut joins its two nodes. Then two primitives owned by
    different nodes (the pieces, a bar's part on either side of its cut owned
    by that side's node, and the spheres) join their owners when the capsules
    around them come within ``clearance_mm``: exact segment distances (capsules
    contain the cylinders, so no contact is missed), for the pairs whose axes,
    sampled every ``s`` mm, come within the largest such distance plus ``s``.
    Pairs of bars sharing a node, and a sphere with its own bars, are exempt:
    :func:`plan_cuts` keeps those apart exactly. A piece cut by a tilted plane
    (``tilt``, :func:`plan_tilted_cuts`) is taken to reach as far as its cut
    ellipse does. (Exact distances rather than sampled ones with a margin keep
    more nodes out of clusters.)
    """
    e, n = bars.edges, len(bars.nodes)
    t0, t1 = bar_trims(bars)
    d, _, length = bar_frames(bars)
    p, q = bars.nodes[e[:, 0]], bars.nodes[e[:, 1]]
    whole = np.isnan(cut)
    c = np.where(whole, 0.5 * length, cut)
    s = 0.25 * float(bars.bar_radius.min())
    # Piece h of bar k: h = 2k (at node e[k,0]) from p + t0 d to the cut, h = 2k + 1 from the cut to q - t1 d.
    rho = np.zeros(len(e)) if tilt is None else np.hypot(tilt[:, 0], tilt[:, 1])
    a = np.stack([p + t0[:, None] * d, p + (c - rho)[:, None] * d], axis=1).reshape(-1, 3)
    b = np.stack([p + (c + rho)[:, None] * d, q - t1[:, None] * d], axis=1).reshape(-1, 3)
    counts = np.maximum(2, np.ceil(np.linalg.norm(b - a, axis=1) / s).astype(int) + 1)
    piece = np.repeat(np.arange(len(a)), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    frac = (np.arange(counts.sum()) - first) / np.repeat(counts - 1, counts)
    pts = np.vstack([a[piece] + frac[:, None] * (b - a)[piece], bars.nodes])
    # Per primitive (piece h, or sphere 2k + v): its segment, radius, owner and bar (-1: a sphere).
    seg_a, seg_b = np.vstack([a, bars.nodes]), np.vstack([b, bars.nodes])
    rad = np.concatenate([np.repeat(bars.bar_radius, 2), bars.node_radius])
    own = np.concatenate([e.ravel(), np.arange(n)])
    bar_of = np.concatenate([np.arange(2 * len(e)) // 2, np.full(n, -1)])
    prim = np.concatenate([piece, 2 * len(e) + np.arange(n)])  # the primitive of every sample
    pairs = cKDTree(pts).query_pairs(2 * float(rad.max()) + clearance_mm + s, output_type="ndarray")
    pair = prim[pairs]
    pair = np.sort(pair[own[pair[:, 0]] != own[pair[:, 1]]], axis=1)
    n_prim = len(own)  # candidates, each once (as int keys: np.unique of rows is 30x slower)
    key = np.unique(pair[:, 0].astype(np.int64) * n_prim + pair[:, 1])
    pair = np.stack([key // n_prim, key % n_prim], axis=1)
    i, j = pair[:, 0], pair[:, 1]
    ends_i = np.where(bar_of[i, None] >= 0, e[np.maximum(bar_of[i], 0)], own[i, None])  # a sphere: its node
    ends_j = np.where(bar_of[j, None] >= 0, e[np.maximum(bar_of[j], 0)], own[j, None])
    share = (ends_i[:, :, None] == ends_j[:, None, :]).any(axis=(1, 2))
    i, j = i[~share], j[~share]
    touch = segment_distance(seg_a[i], seg_b[i], seg_a[j], seg_b[j]) < rad[i] + rad[j] + clearance_mm
    links = np.vstack([np.stack([own[i[touch]], own[j[touch]]], 1), e[whole]])
    g = coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]
