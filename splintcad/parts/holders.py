"""Automatic holder placement along the split of a lattice splint.

The split plane contains the limb axis; ``split_angle_deg`` turns it about the
axis. At 0 deg the plane is spanned by the axis and ``axis.u`` (the
cross-section's width), so its normal is ``axis.v`` and the splint splits into a
``top`` (the side the normal points to) and a ``bottom``. The plane cuts the
tube-shaped lattice surface along two *split lines*, one on each side of the
axis (``side = +1`` towards ``+e``, the in-plane lateral direction, ``-1``
opposite).

Holders go on both lines, evenly spaced along the axis inside the line's axial
extent with a margin from the rims. Each holder's local frame (see
``splintcad.templates``) is: origin on the lattice surface on the split line,
Z = outward surface normal projected into the split plane, X = limb axis
(already in the plane), so local +Y is the split normal (up to sign) and a
straddling template is cut symmetrically.

Each holder is then fitted (:func:`fit_holder`, :func:`conform`): it slides
along its split line to the nearest spot where bars run under it, and its
skin-facing side is cut to the skin's offset surface at
``holder_clearance_mm``, so it follows any limb's curvature instead of
sitting on it as a flat block. Only a split line with no bars under a holder
fails, saying which parameters to change.

All lengths are mm, volumes mm^3, angles degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh

from ..brep.occ import compound, solids_of, subshapes
from ..errors import StageError
from ..lattice.lattice import Lattice
from ..mesh.axis import LimbAxis
from ..templates import frame_location
from .skin import bar_samples



# --------------------------------------------------------------------------- the plane


@dataclass(frozen=True, eq=False)
class SplitPlane:
    """The split plane: through ``point`` with unit ``normal`` (mm).

    ``axis_dir`` (the limb axis, distal -> proximal) and ``lateral`` (in-plane,
    perpendicular to the axis) span the plane; ``normal = axis_dir x lateral``.
    The ``top`` part is on the side the normal points to.
    """

    point: np.ndarray
    normal: np.ndarray
    axis_dir: np.ndarray
    lateral: np.ndarray
    angle_deg: float

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (mm) of points from the plane, positive on the top side."""
        return (np.asarray(points, float) - self.point) @ self.normal

    def as_dict(self) -> dict:
        return {"point": self.point.tolist(), "normal": self.normal.tolist(),
                "axis_dir": self.axis_dir.tolist(), "lateral": self.lateral.tolist(),
                "angle_deg": self.angle_deg}


def split_plane(axis: LimbAxis, angle_deg: float = 0.0) -> SplitPlane:
    """The plane through the limb axis, turned by ``angle_deg`` about it.

    At 0 deg it contains ``axis.u`` and its normal is ``axis.v``; a positive
    angle turns it right-handed about ``axis.direction``.
    """
    a = math.radians(float(angle_deg))
    d = _unit(axis.direction)
    lateral = _unit(math.cos(a) * np.asarray(axis.u, float) + math.sin(a) * np.asarray(axis.v, float))
    normal = _unit(np.cross(d, lateral))
    return SplitPlane(np.asarray(axis.origin, float).copy(), normal, d, lateral, float(angle_deg))


# --------------------------------------------------------------------------- split lines


@dataclass(frozen=True, eq=False)
class SplitLine:
    """Where the split plane cuts the lattice surface on one side of the axis.

    segments: (k, 2, 3) section segments (mm) on this side, world frame.
    faces: (k,) index of the surface face each segment lies in.
    side: +1 (towards ``plane.lateral``) or -1.
    t_range: (min, max) axial coordinate of the line, mm along the axis from ``axis.origin``.
    """

    segments: np.ndarray
    faces: np.ndarray
    side: int
    t_range: tuple[float, float]

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(self.segments[:, 1] - self.segments[:, 0], axis=1).sum())


def split_lines(surface: trimesh.Trimesh, axis: LimbAxis, plane: SplitPlane) -> tuple[SplitLine, SplitLine]:
    """The two lines (side +1, side -1) where ``plane`` cuts ``surface``.

    Raises :class:`StageError` if the plane misses the surface on one side
    (the lattice does not go round the limb there).
    """
    segs, faces = trimesh.intersections.mesh_plane(surface, plane.normal, plane.point, return_faces=True)
    segs = np.asarray(segs, float).reshape(-1, 2, 3)
    faces = np.asarray(faces, np.int64)
    # Drop zero-length segments (a vertex exactly on the plane) so no line is made of points.
    keep = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1) > 1e-9
    segs, faces = segs[keep], faces[keep]
    lateral = (segs.mean(axis=1) - plane.point) @ plane.lateral
    lines = []
    for side in (+1, -1):
        mask = side * lateral > 0
        if not mask.any():
            raise StageError(f"the split plane (angle {plane.angle_deg:g} deg) does not cut the lattice "
                             f"surface on side {side:+d} of the axis")
        t = (segs[mask].reshape(-1, 3) - axis.origin) @ axis.direction
        lines.append(SplitLine(segs[mask], faces[mask], side, (float(t.min()), float(t.max()))))
    return lines[0], lines[1]


def point_on_line(line: SplitLine, axis: LimbAxis, t: float) -> tuple[np.ndarray, int]:
    """The point of ``line`` at axial coordinate ``t`` (mm) and the surface face it lies in.

    Where the line crosses ``t`` several times (a wavy line), the crossing
    farthest from the axis is taken: the holder belongs on the outside.
    """
    ends_t = (line.segments - axis.origin) @ axis.direction  # (k, 2)
    lo, hi = ends_t.min(axis=1), ends_t.max(axis=1)
    hit = np.nonzero((lo <= t) & (t <= hi))[0]
    if len(hit) == 0:  # t at the very end of the line: take the nearest end point
        pts = line.segments.reshape(-1, 3)
        k = int(np.argmin(np.abs(ends_t.ravel() - t)))
        return pts[k], int(line.faces[k // 2])
    span = ends_t[hit, 1] - ends_t[hit, 0]
    s = np.where(np.abs(span) > 1e-12, (t - ends_t[hit, 0]) / np.where(span == 0, 1, span), 0.5)
    pts = line.segments[hit, 0] + s[:, None] * (line.segments[hit, 1] - line.segments[hit, 0])
    radial = np.linalg.norm(np.cross(pts - axis.origin, axis.direction), axis=1)
    k = int(np.argmax(radial))
    return pts[k], int(line.faces[hit[k]])


def outward_normal(surface: trimesh.Trimesh, axis: LimbAxis, point: np.ndarray, radius_mm: float) -> np.ndarray:
    """Unit outward normal of ``surface`` at ``point``, averaged over ``radius_mm``.

    Area-weighted mean of the normals of the faces whose centroid is within
    ``radius_mm``: a flat-bottomed holder sits on the surface's mean tangent
    plane under it, not on one facet's. The sign is made to point away from
    the limb axis, whatever the surface's winding.
    """
    centres = surface.triangles_center
    near = np.linalg.norm(centres - point, axis=1) <= radius_mm
    if not near.any():
        near = np.zeros(len(centres), bool)
        near[int(np.argmin(np.linalg.norm(centres - point, axis=1)))] = True
    normals = surface.face_normals[near]
    radial = _radial(axis, centres[near])
    # Orient each face by itself first: a surface read from a file may be wound either way.
    normals = normals * np.where(np.einsum("ij,ij->i", normals, radial) < 0, -1.0, 1.0)[:, None]
    n = surface.area_faces[near] @ normals
    return _unit(n)


# --------------------------------------------------------------------------- placement


@dataclass(frozen=True, eq=False)
class Placement:
    """Where one holder goes (world frame, mm).

    origin: on the lattice surface on the split line.
    x_axis, z_axis: the template frame's X (limb axis) and Z (outward), in the split plane.
    t_mm: axial coordinate along the limb axis from ``axis.origin``.
    t_from_distal_mm: the same measured from the scan's distal end.
    side: the split line (+1 / -1).
    index: position along the line, distal first.
    slide_mm: how far it slid along its line from its evenly spaced place to reach bars.
    skin_clearance_mm: smallest distance of its tessellated surface from the skin (outside).
    bars_touched: number of bars running under it.
    """

    origin: np.ndarray
    x_axis: np.ndarray
    z_axis: np.ndarray
    t_mm: float
    t_from_distal_mm: float
    side: int
    index: int
    slide_mm: float = 0.0
    skin_clearance_mm: float = float("nan")
    bars_touched: int = 0

    @property
    def name(self) -> str:
        return f"holder_{'a' if self.side > 0 else 'b'}{self.index}"

    @property
    def location(self) -> Any:
        """The holder's frame as a build123d ``Location`` (local -> world): what places its template."""
        return frame_location(self.origin, self.x_axis, self.z_axis)

    @property
    def axes(self) -> np.ndarray:
        """(3, 3): the local X, Y (= Z x X, the split normal up to sign) and Z axes in the world, as rows."""
        return np.stack([self.x_axis, np.cross(self.z_axis, self.x_axis), self.z_axis])

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) in the holder's local frame, mm (vectorised)."""
        return (np.asarray(points, float) - self.origin) @ self.axes.T

    def to_world(self, local: np.ndarray) -> np.ndarray:
        """Local points (..., 3) in the world, mm (vectorised)."""
        return self.origin + np.asarray(local, float) @ self.axes

    def as_dict(self) -> dict:
        return {"name": self.name, "side": self.side, "index": self.index,
                "origin_mm": np.round(self.origin, 4).tolist(),
                "x_axis": np.round(self.x_axis, 6).tolist(), "z_axis": np.round(self.z_axis, 6).tolist(),
                "t_mm": round(self.t_mm, 3), "t_from_distal_mm": round(self.t_from_distal_mm, 3),
                "slide_mm": round(self.slide_mm, 4), "skin_clearance_mm": round(self.skin_clearance_mm, 4),
                "bars_touched": self.bars_touched}


def axial_positions(t_range: tuple[float, float], count: int, margin_mm: float) -> np.ndarray:
    """``count`` axial coordinates evenly spaced in ``t_range`` shrunk by ``margin_mm`` at each end.

    One holder goes in the middle; more include both shrunk ends. Raises
    :class:`StageError` (saying what to change) when the range is too short to keep the margin.
    """
    if count < 1:
        raise ValueError(f"holders_per_side must be >= 1, got {count}")
    a, b = t_range[0] + margin_mm, t_range[1] - margin_mm
    if b < a:
        raise StageError(f"the split line ({t_range[1] - t_range[0]:.1f} mm along the axis) is shorter than twice "
                         f"the rim margin ({margin_mm:.1f} mm): no room for a holder there; change split_angle_deg "
                         f"(the split line's place round the limb) or holders_per_side, or lengthen the splint "
                         f"(trim_distal_mm, trim_proximal_mm)")
    if count == 1:
        return np.array([(a + b) / 2])
    return np.linspace(a, b, count)


def frame_at(surface: trimesh.Trimesh, axis: LimbAxis, plane: SplitPlane, line: SplitLine, t: float,
             normal_radius_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origin, x_axis, z_axis) of a holder on ``line`` at axial ``t``; x and z lie in the split plane."""
    origin, _face = point_on_line(line, axis, t)
    n = outward_normal(surface, axis, origin, normal_radius_mm)
    z = _unit(n - (n @ plane.normal) * plane.normal)  # into the plane: +Y is then the split normal
    x = _unit(plane.axis_dir - (plane.axis_dir @ z) * z)  # the axis, made perpendicular to z (stays in plane)
    return origin, x, z


def place_holders(
    lattice: Lattice,
    axis: LimbAxis,
    plane: SplitPlane,
    *,
    per_side: int = 3,
    holder_length_mm: float = 12.0,
    rim_margin_mm: float | None = None,
    normal_radius_mm: float | None = None,
    t_window: tuple[float, float] | None = None,
) -> list[Placement]:
    """Positions and frames of ``per_side`` holders on each split line (unchecked).

    Args:
        lattice: the lattice; holders sit on ``lattice.support`` (the offset
            skin patch, or the lattice's own triangles when it has none).
        axis: the limb axis.
        plane: the split plane (see :func:`split_plane`).
        per_side: holders per split line.
        holder_length_mm: the holder's extent along the axis (X).
        rim_margin_mm: distance from each end of the split line to the nearest
            holder centre; default half the holder length plus half a bar radius,
            so the holder's end wall cuts through the rim bar (a bar radius from its
            centreline it would touch a rim bar square to the axis along a line, a
            tangency the fuse cannot resolve).
        normal_radius_mm: radius over which the surface normal is averaged;
            default half the holder length.
        t_window: (min, max) axial coordinates (mm from ``axis.origin``) the
            holders keep to, e.g. the forearm part of a wrist splint; default
            the whole split line.

    Returns placements side +1 first, each line distal to proximal.
    """
    surface = lattice.support.mesh
    margin = 0.5 * (holder_length_mm + lattice.bar_radius_mm) if rim_margin_mm is None else rim_margin_mm
    radius = 0.5 * holder_length_mm if normal_radius_mm is None else normal_radius_mm
    out: list[Placement] = []
    for line in split_lines(surface, axis, plane):
        t_range = line.t_range if t_window is None else (max(line.t_range[0], t_window[0]),
                                                         min(line.t_range[1], t_window[1]))
        for i, t in enumerate(axial_positions(t_range, per_side, margin)):
            origin, x, z = frame_at(surface, axis, plane, line, float(t), radius)
            out.append(Placement(origin, x, z, float(t), float(t - axis.t_distal), line.side, i))
    return out


# --------------------------------------------------------------------------- checks and fit


#: Spacing (mm) of the grid on which a holder's underside is fitted to the skin.
CONFORM_GRID_MM = 1.0
#: The fitted underside runs on this far (mm) past the holder's footprint, so it cuts all of it.
CONFORM_MARGIN_MM = 1.0
#: Extra offsets (mm) tried in turn when a holder's walls come too close to a steep skin.
WIDEN_MM = (0.0, 0.25, 0.5, 1.0, 2.0)
#: Step (mm) by which a holder with no bar under it slides along its split line.
SLIDE_STEP_MM = 1.0


def bars_under(placement: Placement, template: Any, nodes: np.ndarray, edges: np.ndarray,
               samples: int = 9) -> int:
    """How many bars run under a holder's footprint (vectorised over the bars).

    A bar counts when a point of its centreline (``samples`` per bar) lies
    inside the template's footprint (local x, y extents) below its top: it is
    then inside the holder, whose conformal underside reaches down to the skin.
    """
    lx, ly, lz = np.moveaxis(placement.to_local(bar_samples(nodes[edges[:, 0]], nodes[edges[:, 1]], samples)), -1, 0)
    (x0, x1), (y0, y1), (_z0, z1) = template.x_extent_mm, template.y_extent_mm, template.z_extent_mm
    inside = (lx > x0) & (lx < x1) & (ly > y0) & (ly < y1) & (lz < z1)
    return int(np.count_nonzero(inside.any(axis=1)))


def reaches_cutter(placement: Placement, template: Any, bars: Any, samples: int = 17) -> bool:
    """Whether any bar or node sphere of ``bars`` (a BarSet) may enter the template's cutter
    (holes, pockets): their centreline samples and centres against the cutter's local bounding box
    grown by their radii. False means re-cutting the holes after the fuse would change nothing."""
    if template.cutter is None:
        return False
    bb = template.cutter.bounding_box()
    lo, hi = np.array(tuple(bb.min)), np.array(tuple(bb.max))
    nodes, edges = bars.nodes, bars.edges
    pts = placement.to_local(bar_samples(nodes[edges[:, 0]], nodes[edges[:, 1]], samples))
    r = np.asarray(bars.bar_radius, float)[:, None, None]
    bar_in = np.all((pts > lo - r) & (pts < hi + r), axis=2).any()
    c = placement.to_local(nodes)
    rn = np.asarray(bars.node_radius, float)[:, None]
    node_in = np.all((c > lo - rn) & (c < hi + rn), axis=1).any()
    return bool(bar_in or node_in)


def underside_heights(placement: Placement, template: Any, skin: Any, clearance_mm: float,
                      grid_mm: float = CONFORM_GRID_MM, margin_mm: float = CONFORM_MARGIN_MM,
                      iterations: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local (x, y, z) grids (mm) of the surface ``clearance_mm`` outside the skin under a holder.

    For each grid column (local x, y over the footprint plus ``margin_mm``)
    the height z where the signed skin distance equals ``clearance_mm`` is
    found by Newton steps along local Z (the distance's slope there from its
    gradient, vectorised over the columns).
    """
    (x0, x1), (y0, y1) = template.x_extent_mm, template.y_extent_mm
    nx = max(3, int(math.ceil((x1 - x0 + 2 * margin_mm) / grid_mm)) + 1)
    ny = max(3, int(math.ceil((y1 - y0 + 2 * margin_mm) / grid_mm)) + 1)
    gx, gy = np.meshgrid(np.linspace(x0 - margin_mm, x1 + margin_mm, nx),
                         np.linspace(y0 - margin_mm, y1 + margin_mm, ny), indexing="ij")
    base = placement.to_world(np.stack([gx, gy, np.zeros_like(gx)], axis=-1))
    z = np.full(gx.shape, float(template.z_extent_mm[0]))
    for _ in range(iterations):
        d, g = skin.query((base + z[..., None] * placement.z_axis).reshape(-1, 3))
        f = (d - clearance_mm).reshape(z.shape)
        slope = np.clip((g @ placement.z_axis).reshape(z.shape), 0.2, 1.0)
        z = z - f / slope
        if np.abs(f).max() < 1e-4:
            break
    return gx, gy, z


def conform(placed: Any, placement: Placement, skin: Any, clearance_mm: float,
            tolerance_mm: float = 0.1, max_widen: int = 4, blocks: dict | None = None) -> tuple[Any, dict]:
    """The placed holder's part with its skin-facing side ``clearance_mm`` outside the skin.

    Under the template's footprint a block reaching down past the skin is
    added, then everything below a surface of planar triangles on the heights
    of :func:`underside_heights` (the skin's offset by ``clearance_mm``), raised
    until it is never below them (:func:`underside_mesh`), is cut away: the
    underside follows the skin round and along the limb, lower than the
    template's own where the skin falls away (so it reaches the bars), higher
    where it rises. Planar faces keep the fuse with the bars fast (their
    intersections with cylinders and spheres are conics; a cylindrical
    underside made it about twice as slow, a B-spline one several times). Where
    the skin is steep, a wall beside a column can come closer to the skin
    than the column's own height says; then the surface is fitted further
    out (:data:`WIDEN_MM` more) until the holder's underside and walls
    (:func:`fitted_clearance`) clear ``clearance_mm - tolerance_mm``. Returns
    the part (build123d, one solid) and facts (mm): the underside's lowest and
    highest local z, the extra offset used, the largest gap left above the
    offset surface, the measured clearance, and ``"fit"`` (the
    :func:`underside_mesh` fit, for :func:`embedding`). ``blocks`` (optional, a dict kept by the
    caller for one build) holds the templates fused with their blocks, made once for all holders.
    """
    for extra in WIDEN_MM[:max_widen + 1]:
        gx, gy, heights = underside_heights(placement, placed.template, skin, clearance_mm + extra)
        part, fit = _cut_to(placed, placement, gx, gy, heights, blocks=blocks)
        measured = fitted_clearance(placement, placed.template, fit, skin)
        if measured >= clearance_mm - tolerance_mm:
            break
    return part, {"underside_min_z_mm": round(float(heights.min()), 4),
                  "underside_max_z_mm": round(float(heights.max()), 4), "underside_extra_mm": extra,
                  "underside": fit["kind"], "underside_gap_mm": round(fit["gap_mm"], 4),
                  "measured_skin_clearance_mm": round(measured, 4), "fit": fit}


def underside_cylinder(gx: np.ndarray, gy: np.ndarray, gz: np.ndarray) -> dict:
    """The analytic underside fitted to the heights gz over (gx, gy) (local mm), never below them.

    A least-squares quadric ``z = a + b x + c y + d y^2`` gives the skin's
    slope along the limb (b) and its curvature round it (d): a convex spot
    (``d < 0``) becomes a cylinder of radius ``-1 / 2d`` whose axis runs along
    the slope, anything flatter or concave a tilted plane. The fit is then
    raised until no grid height is above it, so the underside stays at least
    the fitted clearance off the skin. Returns ``{"kind": "cylinder" | "plane",
    ...}`` with the local parameters and ``"gap_mm"``: the largest distance
    (along z) left between the underside and the heights.
    """
    x, y, z = gx.ravel(), gy.ravel(), gz.ravel()
    a, b, c, d = np.linalg.lstsq(np.stack([np.ones_like(x), x, y, y * y], axis=1), z, rcond=None)[0]
    if d < -1e-3:  # convex, radius under 500 mm
        radius = -0.5 / d
        yc = -c / (2 * d)
        centre0 = a - c * c / (4 * d) - radius  # circle centre height at x = 0 (apex minus R)
        model = centre0 + b * x + np.sqrt(np.maximum(radius ** 2 - (y - yc) ** 2, 0.0))
        lift = float(np.max(z - model))
        return {"kind": "cylinder", "radius": radius, "y": yc, "z0": centre0 + lift, "slope": b,
                "gap_mm": float(np.max(model + lift - z))}
    a, b, c = np.linalg.lstsq(np.stack([np.ones_like(x), x, y], axis=1), z, rcond=None)[0]
    model = a + b * x + c * y
    lift = float(np.max(z - model))
    return {"kind": "plane", "z0": a + lift, "slope": b, "slope_y": c, "gap_mm": float(np.max(model + lift - z))}


#: A holder's triangulated underside sits at most this far (mm, along local z) above the skin's offset
#: surface at the points of its fitting grid: its nodes' rows and columns are added until it does.
UNDERSIDE_GAP_MM = 0.25


def _tin_z(xs: np.ndarray, ys: np.ndarray, zs: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The height field of triangles over the grid (xs, ys) with node heights zs (each cell split
    along its (0,0)-(1,1) diagonal), at local (x, y); clamped to the grid."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    i = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, len(xs) - 2)
    j = np.clip(np.searchsorted(ys, y, side="right") - 1, 0, len(ys) - 2)
    s = np.clip((x - xs[i]) / (xs[i + 1] - xs[i]), 0.0, 1.0)
    t = np.clip((y - ys[j]) / (ys[j + 1] - ys[j]), 0.0, 1.0)
    z00, z10, z01, z11 = zs[i, j], zs[i + 1, j], zs[i, j + 1], zs[i + 1, j + 1]
    return np.where(s >= t, z00 + s * (z10 - z00) + t * (z11 - z10), z00 + s * (z11 - z01) + t * (z01 - z00))


def _tin_gap(gx: np.ndarray, gy: np.ndarray, gz: np.ndarray, ix: list, iy: list) -> tuple[float, np.ndarray]:
    """(gap, deviation) of the triangles on grid rows ``ix`` and columns ``iy``: the deviation gz - TIN
    at every grid point; the gap its range, how far above a grid height the TIN sits once raised to
    clear them all."""
    dev = gz - _tin_z(gx[ix, 0], gy[0, iy], gz[np.ix_(ix, iy)], gx, gy)
    return float(dev.max() - dev.min()), dev


def underside_mesh(gx: np.ndarray, gy: np.ndarray, gz: np.ndarray, gap_mm: float = UNDERSIDE_GAP_MM) -> dict:
    """The triangulated underside over the local grid heights gz at (gx, gy): never below them and at
    most ``gap_mm`` above them.

    Nodes on some grid rows and columns, planar triangles between. From the four corners, the row
    or the column through the grid point farthest from the triangles is added (whichever leaves the
    smaller gap) until the triangles, raised to clear every grid height, stay within ``gap_mm`` of
    them: so the nodes follow the skin round and along the limb, densely only where it bends (a
    limb straight along its axis gets strips across it). Few planar faces keep the fuse with the
    bars' cylinders and spheres cheap: their intersections are conics, and each face a bar crosses
    is one more. Returns ``{"kind": "mesh", "x", "y", "z"}`` (node coordinates, mm) and
    ``"gap_mm"``: the largest distance (along z) left above a grid height.
    """
    nx, ny = gz.shape
    ix, iy = [0, nx - 1], [0, ny - 1]
    gap, dev = _tin_gap(gx, gy, gz, ix, iy)
    while gap > gap_mm:
        i, j = (int(k) for k in np.unravel_index(int(np.argmax(np.abs(dev))), dev.shape))
        tries = []
        if i not in ix:
            rows = sorted(ix + [i])
            tries.append((_tin_gap(gx, gy, gz, rows, iy), rows, iy))
        if j not in iy:
            cols = sorted(iy + [j])
            tries.append((_tin_gap(gx, gy, gz, ix, cols), ix, cols))
        if not tries:  # the farthest point is a node (the TIN passes through its nodes): nothing to add
            break
        (gap, dev), ix, iy = min(tries, key=lambda tr: tr[0][0])
    xs, ys = gx[ix, 0], gy[0, iy]
    zs = gz[np.ix_(ix, iy)].astype(float)
    zs = zs + float(np.max(gz - _tin_z(xs, ys, zs, gx, gy)))
    return {"kind": "mesh", "x": xs, "y": ys, "z": zs, "gap_mm": float(np.max(_tin_z(xs, ys, zs, gx, gy) - gz))}


def _below_mesh(fit: dict, bottom_z: float):
    """The solid under a triangulated underside (:func:`underside_mesh`) down to ``bottom_z``, local frame (OCCT).

    Built as one shell whose faces share their vertices and edges (each planar polygon wound
    round its outward normal), so nothing needs sewing."""
    from OCP.BRep import BRep_Builder
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeSolid, \
        BRepBuilderAPI_MakeVertex
    from OCP.BRepLib import BRepLib
    from OCP.gp import gp_Dir, gp_Pln, gp_Pnt
    from OCP.TopoDS import TopoDS_Shell, TopoDS_Wire

    xs, ys, zs = fit["x"], fit["y"], fit["z"]
    builder = BRep_Builder()
    vertices: dict = {}
    edges: dict = {}

    def vertex(p: tuple):
        if p not in vertices:
            vertices[p] = BRepBuilderAPI_MakeVertex(gp_Pnt(*p)).Vertex()
        return vertices[p]

    def face(points: list, outward: tuple):
        pts = [tuple(float(c) for c in q) for q in points]
        arr = np.array(pts)
        normal = np.cross(arr - arr.mean(axis=0), np.roll(arr, -1, axis=0) - arr.mean(axis=0)).sum(axis=0)
        if normal @ np.asarray(outward, float) < 0:  # wind it round its outward normal
            pts, normal = pts[::-1], -normal
        wire = TopoDS_Wire()
        builder.MakeWire(wire)
        for a, b in zip(pts, pts[1:] + pts[:1]):
            key = (a, b) if a < b else (b, a)
            if key not in edges:
                edges[key] = BRepBuilderAPI_MakeEdge(vertex(key[0]), vertex(key[1])).Edge()
            builder.Add(wire, edges[key] if key[0] == a else edges[key].Reversed())
        wire.Closed(True)
        plane = gp_Pln(gp_Pnt(*pts[0]), gp_Dir(*(normal / np.linalg.norm(normal)).tolist()))
        made = BRepBuilderAPI_MakeFace(plane, wire, True)
        if not made.IsDone():
            raise StageError("the triangulated underside of a holder does not close")
        return made.Face()

    top = lambda i, j: (xs[i], ys[j], zs[i, j])  # noqa: E731
    up, down = (0.0, 0.0, 1.0), (0.0, 0.0, -1.0)
    faces = []
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            faces.append(face([top(i, j), top(i + 1, j), top(i + 1, j + 1)], up))
            faces.append(face([top(i, j), top(i + 1, j + 1), top(i, j + 1)], up))
    nx, ny = len(xs) - 1, len(ys) - 1
    for side in (0, 1):  # the four walls, each one planar polygon, and the bottom
        j = side * ny
        faces.append(face([top(i, j) for i in range(nx + 1)] + [(xs[-1], ys[j], bottom_z), (xs[0], ys[j], bottom_z)],
                          (0.0, 2.0 * side - 1.0, 0.0)))
        i = side * nx
        faces.append(face([top(i, j) for j in range(ny + 1)] + [(xs[i], ys[-1], bottom_z), (xs[i], ys[0], bottom_z)],
                          (2.0 * side - 1.0, 0.0, 0.0)))
    faces.append(face([(xs[0], ys[0], bottom_z), (xs[-1], ys[0], bottom_z), (xs[-1], ys[-1], bottom_z),
                       (xs[0], ys[-1], bottom_z)], down))
    shell = TopoDS_Shell()
    builder.MakeShell(shell)
    for f in faces:
        builder.Add(shell, f)
    shell.Closed(True)
    solid = BRepBuilderAPI_MakeSolid(shell).Solid()
    if not BRepLib.OrientClosedSolid_s(solid):
        raise StageError("the triangulated underside of a holder does not bound a solid")
    return solid


def underside_z(fit: dict, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Local z (mm) of a fitted underside (:func:`underside_mesh` or :func:`underside_cylinder`) over local (x, y)."""
    if fit["kind"] == "mesh":
        return _tin_z(fit["x"], fit["y"], fit["z"], x, y)
    if fit["kind"] == "cylinder":
        return fit["z0"] + fit["slope"] * x + np.sqrt(np.maximum(fit["radius"] ** 2 - (y - fit["y"]) ** 2, 0.0))
    return fit["z0"] + fit["slope"] * x + fit["slope_y"] * y


#: A holder must take in at least one bar this deep (as a fraction of the bar radius) past its underside.
MIN_EMBED_FRACTION = 0.5


def embedding(placement: Placement, template: Any, fit: dict, nodes: np.ndarray, edges: np.ndarray,
              bar_radius: np.ndarray | float, samples: int = 17) -> float:
    """How deep (mm) the deepest bar reaches into a holder past its fitted underside: the bar's top
    (centreline + radius) above the underside, at centreline points inside the footprint less a bar
    radius and below the holder's top. Negative (or -inf) when no bar reaches it: the holder and the
    bars would not fuse into one solid."""
    r = np.broadcast_to(np.asarray(bar_radius, float), (len(edges),))[:, None]
    lx, ly, lz = np.moveaxis(placement.to_local(bar_samples(nodes[edges[:, 0]], nodes[edges[:, 1]], samples)), -1, 0)
    (x0, x1), (y0, y1), (_z0, z1) = template.x_extent_mm, template.y_extent_mm, template.z_extent_mm
    inside = (lx > x0 + r) & (lx < x1 - r) & (ly > y0 + r) & (ly < y1 - r) & (lz < z1)
    if not inside.any():
        return float("-inf")
    depth = lz + r - underside_z(fit, lx, ly)
    return float(depth[inside].max())


#: A holder's skin-side block reaches at least this far (mm) below the template's underside, so that
#: one block (fused with the template once per build) serves every holder whose skin lies above it.
BLOCK_DEPTH_MM = 15.0


def _cut_to(placed: Any, placement: Placement, gx: np.ndarray, gy: np.ndarray, gz: np.ndarray,
            mesh: bool = True, blocks: dict | None = None) -> tuple[Any, dict]:
    """The placed holder fused with a block under its footprint and cut below the surface fitted to
    the local grid heights (gx, gy, gz): triangulated (:func:`underside_mesh`), or with ``mesh=False``
    the analytic :func:`underside_cylinder`; (one build123d solid, fit).

    The block reaches from :data:`BLOCK_DEPTH_MM` below the template's underside (or 1 mm below the
    lowest height, if lower) up to 0.5 mm above the highest height (at least 0.5 mm above the
    template's underside, at most half its height); everything below the fitted surface is cut
    away, so the depth does not change the result. The template fused with its block is kept in
    ``blocks`` (keyed by the template and the block's extent), both in the template's frame."""
    import build123d as bd
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Cut, BRepAlgoAPI_Fuse

    template = placed.template
    fit = underside_mesh(gx, gy, gz) if mesh else underside_cylinder(gx, gy, gz)
    (x0, x1), (y0, y1), (z0, z1) = template.x_extent_mm, template.y_extent_mm, template.z_extent_mm
    bottom = min(z0 - BLOCK_DEPTH_MM, float(gz.min()) - 1.0)
    top = min(z0 + 0.5 * (z1 - z0), max(z0 + 0.5, float(gz.max()) + 0.5))
    key = (id(template), bottom, top)
    if blocks is not None and key in blocks:
        with_block = blocks[key][1]
    else:
        block = bd.Pos(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (bottom + top)) * bd.Box(x1 - x0, y1 - y0, top - bottom)
        fused = _boolean(BRepAlgoAPI_Fuse(), template.part.wrapped, block.wrapped)
        if not fused.IsDone():
            raise StageError(f"{placement.name}: fusing its skin-side block failed")
        with_block = fused.Shape()
        if blocks is not None:
            blocks[key] = (template, with_block)  # the template kept alive: its id stays its own
    span = 2.0 * (x1 - x0 + y1 - y0) + 40.0
    tilt = float(np.degrees(np.arctan(fit.get("slope", 0.0))))  # rotation about local -Y raising +x
    if fit["kind"] == "mesh":
        below = bd.Solid(_below_mesh(fit, bottom - 2.0))
    elif fit["kind"] == "cylinder":
        # Everything inside the cylinder (the limb's side of the underside) is cut away.
        below = (bd.Pos(0, fit["y"], fit["z0"]) * bd.Rot(0, -tilt, 0) * bd.Rot(0, 90, 0)
                 * bd.Cylinder(fit["radius"], span))
    else:
        tilt_y = float(np.degrees(np.arctan(fit["slope_y"])))
        below = (bd.Pos(0, 0, fit["z0"]) * bd.Rot(tilt_y, -tilt, 0)
                 * bd.Pos(0, 0, -0.5 * span) * bd.Box(span, span, span))
    cut = _boolean(BRepAlgoAPI_Cut(), with_block, below.wrapped)
    if not cut.IsDone():
        raise StageError(f"{placement.name}: cutting its underside to the skin failed")
    solids = solids_of(cut.Shape())
    if len(solids) != 1:
        raise StageError(f"{placement.name}: fitting its underside to the skin left {len(solids)} solids")
    part = placed.location * bd.Part(compound(solids))  # a bare solid in a build123d 0.10 Part reports volume 0
    part.label = placed.part.label
    return part, fit


def _boolean(op: Any, argument: Any, tool: Any) -> Any:
    """``op`` (a BRepAlgoAPI boolean) of one argument and one tool, run non-destructively: it leaves
    the tolerances of its inputs as they were, so a template's shape shared by all the holders (and
    their worker processes) gives each the same result whatever was cut from it before."""
    from OCP.TopTools import TopTools_ListOfShape

    args, tools = TopTools_ListOfShape(), TopTools_ListOfShape()
    args.Append(argument)
    tools.Append(tool)
    op.SetArguments(args)
    op.SetTools(tools)
    op.SetNonDestructive(True)
    op.Build()
    return op


#: Spacing (mm) of the points on a fitted holder's underside and walls whose skin distance is measured.
CLEARANCE_SAMPLE_MM = 0.5


def fitted_clearance(placement: Placement, template: Any, fit: dict, skin: Any,
                     step_mm: float = CLEARANCE_SAMPLE_MM) -> float:
    """Smallest signed distance (mm) from the skin of a fitted holder's skin-facing surfaces: its
    underside (the fitted surface over the footprint) and its four walls from there up to its top,
    sampled every ``step_mm`` (vectorised). The walls are taken as the footprint's sides, so
    chamfers only make the true clearance larger."""
    (x0, x1), (y0, y1), (_z0, z1) = template.x_extent_mm, template.y_extent_mm, template.z_extent_mm
    xs = np.linspace(x0, x1, max(2, int(math.ceil((x1 - x0) / step_mm)) + 1))
    ys = np.linspace(y0, y1, max(2, int(math.ceil((y1 - y0) / step_mm)) + 1))
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    under = np.stack([gx.ravel(), gy.ravel(), underside_z(fit, gx.ravel(), gy.ravel())], axis=1)
    rim = np.concatenate([np.stack([xs, np.full_like(xs, y), ], axis=1) for y in (y0, y1)]
                         + [np.stack([np.full_like(ys, x), ys], axis=1) for x in (x0, x1)])
    zb = underside_z(fit, rim[:, 0], rim[:, 1])
    levels = np.linspace(0.0, 1.0, max(2, int(math.ceil((z1 - zb.min()) / step_mm)) + 1))
    wz = zb[:, None] + levels[None, :] * np.maximum(z1 - zb, 0.0)[:, None]
    walls = np.concatenate([np.repeat(rim, len(levels), axis=0), wz.reshape(-1, 1)], axis=1)
    local = np.concatenate([under, walls])
    return float(skin.distance(placement.to_world(local)).min())


def part_skin_clearance(part: Any, skin: Any, tolerance_mm: float = 0.05) -> float:
    """Smallest signed distance (mm) of a build123d part's tessellation vertices from the skin."""
    verts, _tris = part.tessellate(tolerance_mm)
    return float(skin.distance(np.array([tuple(v) for v in verts], float)).min())


def fit_holder(placement: Placement, template: Any, line: SplitLine, surface: trimesh.Trimesh, axis: LimbAxis,
               plane: SplitPlane, nodes: np.ndarray, edges: np.ndarray, normal_radius_mm: float,
               *, per_side: int, step_mm: float = SLIDE_STEP_MM, reach_mm: float | None = None,
               t_window: tuple[float, float] | None = None,
               accept: Any = None) -> Placement | tuple[Placement, Any]:
    """The placement itself when bars run under the holder there, else the nearest spot along its split
    line (``step_mm`` at a time, either way, up to ``reach_mm``, inside ``t_window`` if given) that has some.

    With ``accept`` (a callable taking a candidate placement and returning ``None`` to go on sliding,
    or a result), a spot with bars under it must also be accepted by it, and ``(placement, result)``
    is returned: e.g. the holder fitted to the skin there, which must take in a bar.

    Raises :class:`StageError` saying what to change when the line has no bars for it anywhere within reach.
    """
    from dataclasses import replace

    half = 0.5 * (template.x_extent_mm[1] - template.x_extent_mm[0])
    lo, hi = line.t_range[0] + half, line.t_range[1] - half
    if t_window is not None:  # e.g. the forearm part of a wrist splint
        lo, hi = max(lo, t_window[0] + half), min(hi, t_window[1] - half)
    reach = (hi - lo) if reach_mm is None else reach_mm
    offsets = [0.0] + [k * step_mm * s for k in range(1, int(reach / step_mm) + 1) for s in (1, -1)]
    for off in offsets:
        t = placement.t_mm + off
        if not lo <= t <= hi:
            continue
        if off:
            origin, x, z = frame_at(surface, axis, plane, line, float(t), normal_radius_mm)
            candidate = replace(placement, origin=origin, x_axis=x, z_axis=z, t_mm=float(t),
                                t_from_distal_mm=float(t - axis.t_distal))
        else:
            candidate = placement
        n = bars_under(candidate, template, nodes, edges)
        if n:
            candidate = replace(candidate, bars_touched=n, slide_mm=abs(off))
            if accept is None:
                return candidate
            result = accept(candidate)
            if result is not None:
                return candidate, result
    raise StageError(f"{placement.name} at t = {placement.t_from_distal_mm:.1f} mm from the distal end: the split "
                     f"line on side {placement.side:+d} has no bars reaching into a holder within {reach:.0f} mm "
                     f"(the line runs {line.t_range[1] - line.t_range[0]:.0f} mm along the axis); change "
                     f"holders_per_side (now {per_side}) or split_angle_deg (now {plane.angle_deg:g})")


# --------------------------------------------------------------------------- small helpers


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, float)
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError("zero vector has no direction")
    return v / n


def _radial(axis: LimbAxis, points: np.ndarray) -> np.ndarray:
    """(n, 3) vectors from the axis line to the points, perpendicular to the axis."""
    d = np.asarray(points, float) - axis.origin
    return d - np.outer(d @ axis.direction, axis.direction)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k,) distance of point ``p`` from each segment a[k]-b[k], mm."""
    ab = b - a
    s = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
    return np.linalg.norm(a + s[:, None] * ab - p, axis=1)
