"""Planning figures for the hubs route: how many nodes end in fused clusters, and how many an oblique cut would free.

A bar without a clear perpendicular cut joins its two nodes into a cluster
(:func:`splintcad.hubs.plan_clusters`), and clusters are fused by OCCT, the
route's one large cost. Such a bar may still have a clear *tilted* planar cut:
one that meets the cylinder in an ellipse w(u) = v + s cos u + t sin u
lying above the first node's envelope and below the second's (each
envelope as :mod:`splintcad.hub_faces` builds it, plus the clearance), found
by a linear programme in (v, s, t). Hubs cannot yet be built with such cuts;
this prints what they would save.

    .venv/bin/python bench/cluster_plan.py

The clusters with oblique cuts are planned with each such bar split at v (a
perpendicular cut there), so their figure is an estimate.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from bench_solid import lattices_for
from splintcad import hubs
from splintcad.hub_faces import _bumps, _envelope_value
from splintcad.solid import prepare_bars

ANGLES = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
MAX_TILT_TAN = 1.0
"""Steepest cut considered: 45 degrees from perpendicular."""


def envelope(bars, k: int, end: int) -> np.ndarray:
    """Bar k's envelope at node ``end`` (mm from that node, at ANGLES about the bar's own frame)."""
    d, seam, _ = hubs._frames(bars)
    ks = np.nonzero((bars.edges == end).any(axis=1))[0]
    sign = np.where(bars.edges[ks, 0] == end, 1.0, -1.0)
    r, big_r = float(bars.bar_radius[k]), float(bars.node_radius[end])
    c, u = _bumps(sign[:, None] * d[ks], seam[ks], np.cross(d[ks], seam[ks]), r)
    row = int(np.nonzero(ks == k)[0][0])
    return _envelope_value(ANGLES, np.sqrt(big_r ** 2 - r ** 2), c[row], u[row]).max(axis=1)


def oblique_cut(bars, k: int, clearance: float = hubs.CLEARANCE_MM) -> float | None:
    """Where (v, mm from the first node) a clear tilted cut of bar k lies, or None."""
    length = hubs._frames(bars)[2][k]
    lo = envelope(bars, k, bars.edges[k, 0]) + clearance
    hi = length - envelope(bars, k, bars.edges[k, 1]) - clearance
    cos, sin, one = np.cos(ANGLES), np.sin(ANGLES), np.ones_like(ANGLES)
    # Maximise the margin m: lo + m <= v + s cos u + t sin u <= hi - m at every angle.
    a_ub = np.vstack([np.stack([-one, -cos, -sin, one], 1), np.stack([one, cos, sin, one], 1)])
    b = float(bars.bar_radius[k]) * MAX_TILT_TAN / np.sqrt(2.0)
    res = linprog([0.0, 0.0, 0.0, -1.0], A_ub=a_ub, b_ub=np.concatenate([-lo, hi]),
                  bounds=[(None, None), (-b, b), (-b, b), (None, 1.0)])
    return float(res.x[0]) if res.success and res.x[3] > 0 else None


def main() -> None:
    print(f"{'lattice':>15} {'bars':>5} {'no cut':>6} {'oblique':>7} {'cluster nodes':>13} {'largest':>7} "
          f"{'with oblique':>12} {'largest':>7}")
    for name, lattice in lattices_for(700) + lattices_for(200):
        bars = prepare_bars(lattice)
        cut = hubs.plan_cuts(bars)
        sizes = np.bincount(hubs.plan_clusters(bars, cut))
        tilted = cut.copy()
        for k in np.nonzero(np.isnan(cut))[0]:
            v = oblique_cut(bars, int(k))
            if v is not None:
                tilted[k] = v
        new = np.bincount(hubs.plan_clusters(bars, tilted))
        print(f"{name:>15} {len(bars.edges):>5} {int(np.isnan(cut).sum()):>6} "
              f"{int(np.isnan(cut).sum() - np.isnan(tilted).sum()):>7} {int(sizes[sizes > 1].sum()):>13} "
              f"{int(sizes.max()):>7} {int(new[new > 1].sum()):>12} {int(new.max()):>7}", flush=True)


if __name__ == "__main__":
    main()
