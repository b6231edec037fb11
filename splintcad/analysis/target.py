"""Design by target: choose ``spacing_mm`` and ``bar_radius_mm`` to meet given targets.

Targets (any of): an open-area fraction of at least ``target_open_area_pct``,
a ``bending`` stiffness of at least ``min_stiffness_n_per_mm`` and an
estimated weight of at most ``max_weight_g``. The search runs over a grid of
five spacings in ``spacing_min_mm`` .. ``spacing_max_mm`` and five bar radii
in ``bar_radius_min_mm`` .. ``bar_radius_max_mm`` (pairs whose spacing is not above the bar diameter are
skipped), on the fast path: the scan is loaded, offset and trimmed once, each
spacing is remeshed and optimised once, and each pair is measured (open
area), solved (the frame model's ``bending`` case) and weighed without a
B-rep. The fast path's offset moves each scan vertex along its normal by the
middle radius (plus clearance) instead of the pipeline's distance-field
offset (tens of seconds); the other radii's offsets differ by at most half the
radius range. The region (splint kind, cuts) is planned as in the build; rim
bars get the rim radius in the frame model, as the rim stage makes them
(``rim_bar_radius_mm`` or ``rim_bar_factor`` x r), but the rim nodes are not
moved onto their cut curve and the weight counts every bar at ``r``. On the wrist scan at 13 mm this gives 168 nodes / 463 bars and
93.0 N/mm against the full pipeline's 171 / 474 and 93.5 N/mm. The build then
runs every stage with the chosen pair.

Weight estimate: node spheres of radius ``R`` plus each bar's cylinder outside
its two end spheres, ``sum pi r^2 (L - 2 sqrt(R^2 - r^2)) + N 4/3 pi R^3``, times
the density (holders not included). Bars overlapping one another just outside
a sphere are counted twice, so it errs heavy: +16 % against the mesh union of
our wrist lattice (88.4 g vs 76.5 g), on the safe side of a weight limit.

Choice: among the pairs meeting every target, the lightest (the most
breathable first on a tie); when only ``max_weight_g`` is given, the
stiffest. No pair meeting them all is an :class:`InputError` listing the
best value reached for each target and the pair closest to meeting them all.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import trimesh

from ..errors import InputError
from ..lattice.lattice import Lattice
from ..lattice.measure import open_hole_areas, triangle_geometry
from ..lattice.optimize import optimize
from ..mesh.axis import limb_axis, profile
from ..mesh.landmarks import find_landmarks
from ..mesh.remesh import remesh
from ..mesh.scan import load_scan, prepare_scan
from ..mesh.trim import plan_limb_region, trim
from ..parts.holders import split_plane
from ..synthetic import example
from .loads import LoadSettings, analyse_strength

GRID = 5


def grid(lo: float, hi: float, n: int = GRID) -> np.ndarray:
    """``n`` values from ``lo`` to ``hi`` (one when they are equal), rounded to 0.01 mm."""
    return np.unique(np.round(np.linspace(lo, hi, n), 2))


def weight_estimate_g(lattice: Lattice, bar_radius_mm: float, node_radius_mm: float, density_g_cm3: float) -> float:
    """Bars outside the node spheres plus the spheres, g (see the module docstring)."""
    r, big = bar_radius_mm, max(node_radius_mm, bar_radius_mm)
    inside = np.sqrt(big**2 - r**2)
    bars = np.sum(np.pi * r**2 * np.maximum(lattice.edge_lengths - 2 * inside, 0.0))
    nodes = len(lattice.vertices) * 4.0 / 3.0 * np.pi * big**3
    return float((bars + nodes) * 1e-3 * density_g_cm3)


def rim_radii(lattice: Lattice, bar_radius_mm: float, params) -> np.ndarray:
    """Per-edge bar radii as the rim stage makes them: rim bars ``rim_bar_radius_mm``, else
    ``rim_bar_factor`` x ``r``; the others ``r``."""
    radii = np.full(len(lattice.edges), bar_radius_mm)
    rim = params.rim_bar_radius_mm if params.rim_bar_radius_mm is not None else params.rim_bar_factor * bar_radius_mm
    be = np.sort(lattice.boundary_edges, axis=1)
    on_rim = (lattice.edges[:, None, :] == be[None, :, :]).all(axis=2).any(axis=1)
    radii[on_rim] = float(rim)
    return radii


def _meets(row: dict, targets: dict) -> bool:
    ok = True
    if targets.get("open_area_pct") is not None:
        ok &= 100 * row["open_area_fraction"] >= targets["open_area_pct"]
    if targets.get("min_stiffness_n_per_mm") is not None:
        ok &= row["bending_n_per_mm"] >= targets["min_stiffness_n_per_mm"]
    if targets.get("max_weight_g") is not None:
        ok &= row["weight_g"] <= targets["max_weight_g"]
    return bool(ok)


def _shortfall(row: dict, targets: dict) -> float:
    """Summed relative shortfall from the targets (0 when all are met)."""
    s = 0.0
    if targets.get("open_area_pct") is not None:
        s += max(0.0, 1 - 100 * row["open_area_fraction"] / targets["open_area_pct"])
    if targets.get("min_stiffness_n_per_mm") is not None:
        s += max(0.0, 1 - row["bending_n_per_mm"] / targets["min_stiffness_n_per_mm"])
    if targets.get("max_weight_g") is not None:
        s += max(0.0, row["weight_g"] / targets["max_weight_g"] - 1)
    return s


@dataclass(frozen=True)
class SearchResult:
    targets: dict
    table: list[dict]
    chosen: dict
    seconds: float

    def as_dict(self) -> dict:
        return {"targets": self.targets, "table": self.table, "chosen": self.chosen}


def search(source, params, progress=None, points: int = GRID) -> SearchResult:
    """Explore the (spacing, bar radius) grid for ``params``' targets; raise when none meets them."""
    start = time.perf_counter()
    targets = {"open_area_pct": params.target_open_area_pct,
               "min_stiffness_n_per_mm": params.min_stiffness_n_per_mm, "max_weight_g": params.max_weight_g}
    spacings = grid(params.spacing_min_mm, params.spacing_max_mm, points)
    radii = grid(params.bar_radius_min_mm, params.bar_radius_max_mm, points)
    r_mid = float(np.round(0.5 * (params.bar_radius_min_mm + params.bar_radius_max_mm), 2))
    base = params.replace(bar_radius_mm=r_mid, spacing_mm=max(params.spacing_mm, 2 * r_mid + 0.01))
    if str(source) == "example":
        scan, _ = prepare_scan(example(seed=params.seed), params.units, source="built-in example")
    else:
        scan, _ = load_scan(source, params.units)
    axis = limb_axis(scan)
    landmarks = find_landmarks(scan, axis)
    # As the region stage: a leg on a foot along the leg, a foot-and-ankle scan along the foot.
    region, axis, prof = plan_limb_region(scan, axis, profile(scan, axis), landmarks, base, source=source)
    offset = trimesh.Trimesh(scan.vertices + (r_mid + params.clearance_mm) * scan.vertex_normals, scan.faces,
                             process=False)
    patch, _ = trim(offset, axis, prof, base, region)
    dorsal = split_plane(axis, params.split_angle_deg).normal
    rows = []
    for s in spacings:
        if not s > 2 * radii.min():
            continue
        lattice = remesh(patch, float(s), r_mid)
        if params.optimizer != "off":
            lattice = optimize(lattice, mode=params.optimizer).lattice
        area = triangle_geometry(lattice.vertices, lattice.faces)[0].sum()
        for r in radii:
            if not s > 2 * r:
                continue
            r = float(r)
            node_r = params.node_radius_mm if params.node_radius_mm is not None else params.node_radius_factor * r
            radii_r = rim_radii(lattice, r, params)
            strength = analyse_strength(lattice, radii_r, settings=LoadSettings(design_load_n=params.design_load_n),
                                        axis=axis.direction, dorsal=dorsal, cases=("bending",))
            b = strength.cases["bending"]
            row = {"spacing_mm": float(s), "bar_radius_mm": r,
                   "open_area_fraction": round(float(open_hole_areas(lattice.vertices, lattice.faces, r).sum() / area), 4),
                   "bending_n_per_mm": round(b.stiffness, 3), "bending_yield_n": round(b.yield_load, 1),
                   "weight_g": round(weight_estimate_g(lattice, r, node_r, params.density_g_cm3), 2),
                   "bars": len(lattice.edges)}
            row["meets"] = _meets(row, targets)
            rows.append(row)
        if progress:
            progress(f"  spacing {s:g} mm: {len(lattice.edges)} bars")
    feasible = [r for r in rows if r["meets"]]
    if not feasible:
        raise InputError(source, "no spacing/bar radius pair in range meets the targets "
                         f"{_describe(targets)}; {_best(rows, targets)}; widen the spacing range "
                         f"{params.spacing_min_mm:g}-{params.spacing_max_mm:g} mm or the bar radius range "
                         f"{params.bar_radius_min_mm:g}-{params.bar_radius_max_mm:g} mm, or relax a target")
    only_weight = targets["max_weight_g"] is not None and targets["open_area_pct"] is None \
        and targets["min_stiffness_n_per_mm"] is None
    if only_weight:
        chosen = max(feasible, key=lambda r: (r["bending_n_per_mm"], -r["spacing_mm"], -r["bar_radius_mm"]))
    else:
        chosen = min(feasible, key=lambda r: (r["weight_g"], -r["open_area_fraction"], r["spacing_mm"]))
    return SearchResult(targets, rows, chosen, time.perf_counter() - start)


def _describe(targets: dict) -> str:
    parts = []
    if targets["open_area_pct"] is not None:
        parts.append(f"open area >= {targets['open_area_pct']:g} %")
    if targets["min_stiffness_n_per_mm"] is not None:
        parts.append(f"bending stiffness >= {targets['min_stiffness_n_per_mm']:g} N/mm")
    if targets["max_weight_g"] is not None:
        parts.append(f"weight <= {targets['max_weight_g']:g} g")
    return "(" + ", ".join(parts) + ")"


def _pair(r: dict) -> str:
    return (f"spacing {r['spacing_mm']:g} mm / bar radius {r['bar_radius_mm']:g} mm: open area "
            f"{100 * r['open_area_fraction']:.1f} %, bending {r['bending_n_per_mm']:.1f} N/mm, {r['weight_g']:.1f} g")


def _best(rows: list[dict], targets: dict) -> str:
    if not rows:
        return "no pair in range could be built (every spacing is at most the bar diameter)"
    out = []
    if targets["open_area_pct"] is not None:
        out.append(f"most open: {_pair(max(rows, key=lambda r: r['open_area_fraction']))}")
    if targets["min_stiffness_n_per_mm"] is not None:
        out.append(f"stiffest: {_pair(max(rows, key=lambda r: r['bending_n_per_mm']))}")
    if targets["max_weight_g"] is not None:
        out.append(f"lightest: {_pair(min(rows, key=lambda r: r['weight_g']))}")
    out.append(f"closest to all: {_pair(min(rows, key=lambda r: _shortfall(r, targets)))}")
    return "best found: " + "; ".join(out)


def stage_target(state) -> dict:
    """Pipeline stage: run the search and build with the chosen spacing and bar radius."""
    result = search(state.source, state.params)
    c = result.chosen
    state.params = state.params.replace(spacing_mm=c["spacing_mm"], bar_radius_mm=c["bar_radius_mm"])
    return {**result.as_dict(),
            "summary": (f"{len(result.table)} pairs explored, chose spacing {c['spacing_mm']:g} mm, bar radius "
                        f"{c['bar_radius_mm']:g} mm (open area {100 * c['open_area_fraction']:.1f} %, bending "
                        f"{c['bending_n_per_mm']:.1f} N/mm, about {c['weight_g']:.0f} g)")}
