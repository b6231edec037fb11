"""The :class:`Holder` record every template returns, parameter checks shared by
the templates, and :func:`place`, which moves a template from its local frame
(see the package docstring) to the world.

All lengths are millimetres, all angles degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Iterable, Sequence

import build123d as bd

from ..brep.occ import from_brep, to_brep
from ..params import NODE_RADIUS_FACTOR

Vec3 = tuple[float, float, float]
#: A hole (or pin) axis: (a point on it, unit direction).
AxisT = tuple[Vec3, Vec3]

#: Node spheres are this many bar radii by default (``DesignParams.node_radius_factor``).
DEFAULT_NODE_RADIUS_FACTOR = NODE_RADIUS_FACTOR
#: Default extra height (mm) of holes and windows above the lattice top, so a
#: node a little off its nominal place still cannot touch them.
LATTICE_MARGIN_MM = 0.25
#: Wall (mm) left above the highest hole feature when a template's height is automatic.
DEFAULT_TOP_WALL_MM = 1.5
#: Cutting tools stick out of the faces by this much (mm) so no face is coplanar.
TOOL_OVERSHOOT_MM = 0.5


# --------------------------------------------------------------------------- record


@dataclass(frozen=True, eq=False)
class Holder:
    """One closure template, built in the local frame.

    Attributes:
        name: template name (the key in ``TEMPLATES``); also ``part.label``.
        part: the solid to fuse to the lattice (one valid build123d solid).
        hole_axes: axes of the screw hole / pin socket, local frame, as
            ``(origin, unit direction)``. After the split each half's hole must
            lie on these axes; empty for a template without a hole.
        straddles_split: True if the part crosses y = 0 and is meant to be cut
            there (each part keeps half); False for a one-sided template.
        side: +1 / -1 for a one-sided template (the side of y = 0 it occupies),
            0 for a straddling one.
        x_extent_mm, y_extent_mm, z_extent_mm: (min, max) of the part along the
            local axes, mm. x is along the limb axis (use it to space holders
            along a split line); z_extent_mm[0] is the lowest point.
        cutter: the negative volumes (holes, pockets, window) as one part in the
            local frame, or None. Subtract it again after fusing with the
            lattice, so that no bar or node can plug a hole. It runs on 0.5 mm
            past the outer faces (so the cut leaves no skin) and never below
            the lattice top, so re-cutting does not notch the bars.
        loose_parts: separately printed parts in their assembled position
            (e.g. the clip's pin), local frame.
        hardware: bought parts needed per holder, as text.
    """

    name: str
    part: bd.Part
    hole_axes: tuple[AxisT, ...]
    straddles_split: bool
    side: int
    x_extent_mm: tuple[float, float]
    y_extent_mm: tuple[float, float]
    z_extent_mm: tuple[float, float]
    cutter: bd.Part | None = None
    loose_parts: tuple[bd.Part, ...] = ()
    hardware: tuple[str, ...] = ()

    def __reduce__(self):
        # Parts as BRep text: build123d's own pickling fails on some (BinTools_ShapeSet::ReadGeometry).
        return (_holder_from, (self.name, _dump(self.part), self.hole_axes, self.straddles_split, self.side,
                               self.x_extent_mm, self.y_extent_mm, self.z_extent_mm, _dump(self.cutter),
                               tuple(_dump(p) for p in self.loose_parts), self.hardware))

    @property
    def footprint_mm(self) -> tuple[float, float]:
        """(length along x, width along y) of the part, mm."""
        return (self.x_extent_mm[1] - self.x_extent_mm[0], self.y_extent_mm[1] - self.y_extent_mm[0])


def make_holder(
    name: str,
    part: bd.Part,
    *,
    hole_axes: Sequence[AxisT],
    straddles_split: bool,
    side: int = 0,
    cutter: bd.Part | None = None,
    loose_parts: Sequence[bd.Part] = (),
    hardware: Sequence[str] = (),
) -> Holder:
    """Label the part, check it is one valid solid, and record its extents."""
    solids = part.solids()
    if len(solids) != 1 or not is_valid(part):
        # A template bug, not a user error: the parameters passed validation.
        raise RuntimeError(f"{name}: template produced {len(solids)} solid(s), valid={is_valid(part)}")
    part.label = name
    for i, loose in enumerate(loose_parts):
        loose.label = f"{name}.loose{i}"
    bb = part.bounding_box()
    return Holder(
        name=name,
        part=part,
        hole_axes=tuple((_vec(o), _unit(d)) for o, d in hole_axes),
        straddles_split=straddles_split,
        side=side,
        x_extent_mm=(bb.min.X, bb.max.X),
        y_extent_mm=(bb.min.Y, bb.max.Y),
        z_extent_mm=(bb.min.Z, bb.max.Z),
        cutter=cutter,
        loose_parts=tuple(loose_parts),
        hardware=tuple(hardware),
    )


# --------------------------------------------------------------------------- checks


def is_valid(shape: bd.Shape) -> bool:
    """``shape.is_valid`` (a property in build123d 0.10, a method in some other versions)."""
    valid = shape.is_valid
    return bool(valid() if callable(valid) else valid)


def require_positive(**values: float) -> None:
    """Raise ValueError naming the first parameter that is not > 0 (or not finite)."""
    for name, value in values.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def require_non_negative(**values: float) -> None:
    """Raise ValueError naming the first parameter that is not >= 0 (or not finite)."""
    for name, value in values.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


def require(condition: bool, name: str, message: str) -> None:
    """Raise ``ValueError("<name> ...: <message>")`` unless condition holds."""
    if not condition:
        raise ValueError(f"{name}: {message}")


@dataclass(frozen=True)
class Base:
    """Where a template meets the lattice, from the shared parameters (mm).

    underside_z: local z of the template's underside (-depth_below_mm).
    lattice_top_z: highest point of the lattice under the template (bars reach
        z = bar_radius, node spheres z = node_radius); holes must stay above it.
    """

    bar_radius_mm: float
    underside_z: float
    lattice_top_z: float


def base_geometry(bar_radius_mm: float, node_radius_mm: float | None, depth_below_mm: float | None) -> Base:
    """Validate the parameters every template shares and derive :class:`Base`.

    ``depth_below_mm`` (default half a bar radius) is how far the underside goes
    below the bar-centreline surface: >= 0 so the template overlaps the bars,
    at most ``bar_radius_mm`` so it never goes below the bars towards the skin
    (the skin is at z = -(bar_radius + clearance)).
    """
    require_positive(bar_radius_mm=bar_radius_mm)
    if node_radius_mm is None:
        node_radius_mm = DEFAULT_NODE_RADIUS_FACTOR * bar_radius_mm
    require_positive(node_radius_mm=node_radius_mm)
    if depth_below_mm is None:
        depth_below_mm = 0.5 * bar_radius_mm
    require_non_negative(depth_below_mm=depth_below_mm)
    require(
        depth_below_mm <= bar_radius_mm,
        "depth_below_mm",
        f"{depth_below_mm} mm would put the underside below the bars "
        f"(must be <= bar_radius_mm = {bar_radius_mm}) and towards the skin",
    )
    return Base(bar_radius_mm, -float(depth_below_mm), max(bar_radius_mm, node_radius_mm))


# --------------------------------------------------------------------------- geometry helpers


def y_cylinder(radius: float, y0: float, y1: float, x: float = 0.0, z: float = 0.0) -> bd.Part:
    """A cylinder of ``radius`` along Y from y0 to y1 (y0 < y1), axis through (x, z)."""
    # Cylinder is built along Z; Rot(X=-90) maps +Z to +Y.
    return bd.Pos(x, (y0 + y1) / 2, z) * bd.Rot(-90, 0, 0) * bd.Cylinder(radius, y1 - y0)


def y_cone(r_at_y0: float, r_at_y1: float, y0: float, y1: float, x: float = 0.0, z: float = 0.0) -> bd.Part:
    """A cone frustum along Y: radius r_at_y0 at y = y0, r_at_y1 at y = y1 (y0 < y1)."""
    return bd.Pos(x, (y0 + y1) / 2, z) * bd.Rot(-90, 0, 0) * bd.Cone(r_at_y0, r_at_y1, y1 - y0)


# --------------------------------------------------------------------------- placement


@dataclass(frozen=True, eq=False)
class PlacedHolder:
    """A template moved to the world by :func:`place` (world frame, mm)."""

    template: Holder
    location: bd.Location
    #: the local frame's axes in the world: x (limb axis), y (split normal), z (outward)
    frame: tuple[Vec3, Vec3, Vec3]
    part: bd.Part
    hole_axes: tuple[AxisT, ...]
    cutter: bd.Part | None
    loose_parts: tuple[bd.Part, ...] = ()

    @property
    def name(self) -> str:
        return self.template.name

    def moved(self, offset_mm: Iterable[float]) -> PlacedHolder:
        """This holder translated by ``offset_mm`` (3,) mm: its parts, location and hole axes (the
        frame's directions and the template stay)."""
        offset = tuple(float(c) for c in offset_mm)
        shift = bd.Location(offset)
        axes = tuple((tuple(o + d for o, d in zip(origin, offset)), direction) for origin, direction in self.hole_axes)
        return replace(self, location=shift * self.location, part=_moved(self.part, shift), hole_axes=axes,
                       cutter=_moved(self.cutter, shift), loose_parts=tuple(_moved(p, shift) for p in self.loose_parts))

    def __reduce__(self):
        # Parts as BRep text (see Holder.__reduce__); the location from its origin and frame.
        origin = tuple(self.location.position)
        return (_placed_from, (self.template, origin, self.frame, _dump(self.part), self.hole_axes,
                               _dump(self.cutter), tuple(_dump(p) for p in self.loose_parts)))


def _moved(part: bd.Part | None, shift: bd.Location) -> bd.Part | None:
    """A copy of ``part`` moved by ``shift`` (build123d's copy keeps its label and colour)."""
    return None if part is None else part.moved(shift)


def _dump(part: bd.Part | None) -> tuple[bytes, str | None] | None:
    """A part as (BRep text, label), for pickling."""
    return None if part is None else (to_brep(part.wrapped), part.label)


def _load(data: tuple[bytes, str | None] | None) -> bd.Part | None:
    if data is None:
        return None
    part = bd.Part(from_brep(data[0]))
    part.label = data[1]
    return part


def _holder_from(name, part, hole_axes, straddles_split, side, x, y, z, cutter, loose, hardware) -> "Holder":
    """Unpickle a :class:`Holder` (see its ``__reduce__``)."""
    return Holder(name, _load(part), hole_axes, straddles_split, side, x, y, z, _load(cutter),
                  tuple(_load(p) for p in loose), hardware)


def _placed_from(template, origin, frame, part, hole_axes, cutter, loose) -> "PlacedHolder":
    """Unpickle a :class:`PlacedHolder` (see its ``__reduce__``)."""
    return PlacedHolder(template, frame_location(origin, frame[0], frame[2]), frame, _load(part), hole_axes,
                        _load(cutter), tuple(_load(p) for p in loose))


def frame_axes(x_axis: Iterable[float], z_axis: Iterable[float]) -> tuple[Vec3, Vec3, Vec3]:
    """Orthonormal (X, Y, Z) from an axis direction and an outward normal.

    Z is kept exactly (the normal decides what is "below", i.e. towards the
    skin); X is made perpendicular to it; Y = Z x X. Raises ValueError if
    either is zero or they are (nearly) parallel.
    """
    z = _unit(z_axis, "z_axis")
    x = _unit(x_axis, "x_axis")
    dot = sum(a * b for a, b in zip(x, z))
    if abs(dot) > 0.999:  # within ~2.6 degrees: the projected X would be noise
        raise ValueError("x_axis is (nearly) parallel to z_axis: the frame is undefined")
    x = _unit(tuple(a - dot * b for a, b in zip(x, z)), "x_axis")
    y = _cross(z, x)
    return x, y, z


def frame_location(origin: Iterable[float], x_axis: Iterable[float], z_axis: Iterable[float]) -> bd.Location:
    """The Location that maps the local template frame to the world (see :func:`frame_axes`)."""
    x, _y, z = frame_axes(x_axis, z_axis)
    return bd.Location(bd.Plane(origin=_vec(origin), x_dir=x, z_dir=z))


def place(holder: Holder, origin: Iterable[float], x_axis: Iterable[float], z_axis: Iterable[float]) -> PlacedHolder:
    """Move a template from its local frame to the world.

    Args:
        holder: a template built in the local frame.
        origin: world point (mm) on the bar-centreline surface on the split line.
        x_axis: world direction of local +X (the limb axis); made
            perpendicular to z_axis if it is not.
        z_axis: world outward surface normal (local +Z), kept exactly.
            Local +Y = Z x X is then the split-plane normal; for a straddling
            template to be cut symmetrically, pass X and Z lying in the split
            plane (e.g. the surface normal projected into it).

    Returns:
        A :class:`PlacedHolder` whose part, cutter, loose parts and hole axes
        are all moved by the same rigid motion.
    """
    x, y, z = frame_axes(x_axis, z_axis)
    loc = frame_location(_vec(origin), x, z)

    def axis(a: AxisT) -> AxisT:
        moved = bd.Axis(*a).located(loc)
        return tuple(moved.position), tuple(moved.direction)  # type: ignore[return-value]

    def move(p: bd.Part) -> bd.Part:
        moved = loc * p
        moved.label = p.label
        return moved

    return PlacedHolder(
        template=holder,
        location=loc,
        part=move(holder.part),
        hole_axes=tuple(axis(a) for a in holder.hole_axes),
        cutter=None if holder.cutter is None else move(holder.cutter),
        loose_parts=tuple(move(p) for p in holder.loose_parts),
        frame=(x, y, z),
    )


# --------------------------------------------------------------------------- hole checks


def cylinder_axes(shape: bd.Shape, radius_mm: float, tol_mm: float = 1e-3) -> list[AxisT]:
    """Axes of the shape's cylindrical faces of the given radius (to find holes after a split)."""
    axes: list[AxisT] = []
    for face in shape.faces():
        if face.geom_type == bd.GeomType.CYLINDER and abs(face.radius - radius_mm) <= tol_mm:
            ax = face.axis_of_rotation
            axes.append((_vec(ax.position), _unit(ax.direction)))
    return axes


def axis_deviation(a: AxisT, b: AxisT) -> tuple[float, float]:
    """How far apart two axes are: (distance of b's origin from line a in mm,
    angle between them in degrees, direction sign ignored)."""
    (pa, da), (pb, db) = a, b
    da, db = _unit(da), _unit(db)
    w = tuple(q - p for p, q in zip(pa, pb))
    along = sum(wi * di for wi, di in zip(w, da))
    offset = _norm(tuple(wi - along * di for wi, di in zip(w, da)))
    cosang = min(1.0, abs(sum(p * q for p, q in zip(da, db))))
    return offset, math.degrees(math.acos(cosang))


# --------------------------------------------------------------------------- small vector maths


def _vec(v: Iterable[float]) -> Vec3:
    t = tuple(float(c) for c in v)  # a build123d Vector iterates too
    if len(t) != 3 or not all(math.isfinite(c) for c in t):
        raise ValueError(f"expected a finite 3D vector, got {v!r}")
    return t  # type: ignore[return-value]


def _norm(v: Vec3) -> float:
    return math.sqrt(sum(c * c for c in v))


def _unit(v: Iterable[float], name: str = "direction") -> Vec3:
    t = _vec(v)
    n = _norm(t)
    if n < 1e-12:
        raise ValueError(f"{name} must be a non-zero vector, got {t}")
    return tuple(c / n for c in t)  # type: ignore[return-value]


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def chamfered_box(length: float, width: float, z0: float, z1: float, chamfer: float) -> bd.Part:
    """Box x in +/-length/2, y in +/-width/2, z in [z0, z1]; top and vertical edges chamfered.

    The bottom edges stay sharp: they are buried in the bars.
    """
    box = bd.Pos(0, 0, (z0 + z1) / 2) * bd.Box(length, width, z1 - z0)
    if chamfer <= 0:
        return box
    edges = [e for e in box.edges() if e.center().Z > z0 + 1e-6]  # all but the 4 bottom edges
    return bd.chamfer(edges, chamfer)
