"""Fuse the holders to the splint, re-cut their holes, and split it into two parts.

Order (each one batched OCCT boolean, so the big lattice solid is processed
three times in all, not once per holder):

1. fuse: the splint solid with every holder part in one ``BRepAlgoAPI_Fuse``;
2. cut: every holder's cutter (holes, nut traps, countersinks) in one
   ``BRepAlgoAPI_Cut``, so no bar or node plugs a hole;
3. split: one ``BRepAlgoAPI_Splitter`` with two planar faces at +/- gap/2
   from the split plane. The pieces on the + side form ``top``, those on the
   - side ``bottom``; the slab between (the gap, print tolerance) is removed
   material, reported as ``gap_volume_mm3``.

A node sphere just across the plane from all its bars leaves a small cap
that is connected to nothing on its side: such fragments are dropped (they
would print as loose crumbs) and reported. A part that is not a single valid
solid after that raises :class:`StageError`.

All lengths mm, volumes mm^3.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Cut, BRepAlgoAPI_Fuse, BRepAlgoAPI_Splitter
from OCP.TopoDS import TopoDS_Shape
from OCP.TopTools import TopTools_ListOfShape

from ..brep.occ import compound, is_valid, solids_of, subshapes, volume_and_centre  # noqa: F401  (re-exported)
from ..errors import StageError
from ..templates import axis_deviation
from .holders import SplitPlane
from .local_split import (  # noqa: F401  (face_separation, separation re-exported)
    bbox_radius, face_boxes, face_separation, plane_face, separation)

#: A dropped fragment larger than this fraction of its part's volume is an error, not a crumb.
MAX_FRAGMENT_FRACTION = 0.01
#: Hole axes of the two halves must agree within this (mm), the issue's tolerance.
COAXIAL_TOL_MM = 0.05
#: Relative error of the volumes that must balance (unsplit = top + bottom + gap + crumbs):
#: OCCT's fixed Gauss rule was 3.5 mm3 (35 ppm) off on a fused example splint with its
#: holders' cylindrical undersides, where adaptive integration to this bound balances to 1e-4 mm3.
VOLUME_REL_ERROR = 1e-8


# --------------------------------------------------------------------------- OCCT helpers


def _list(shapes: Sequence[TopoDS_Shape]) -> TopTools_ListOfShape:
    out = TopTools_ListOfShape()
    for s in shapes:
        out.Append(s)
    return out


def _boolean(op, args: Sequence[TopoDS_Shape], tools: Sequence[TopoDS_Shape], what: str) -> TopoDS_Shape:
    """Run a batched OCCT boolean; parallel, with oriented-box pre-filtering (fewer face pairs)
    and no history of which input face became which (nothing here asks for it)."""
    op.SetArguments(_list(args))
    op.SetTools(_list(tools))
    op.SetRunParallel(True)
    op.SetUseOBB(True)
    op.SetToFillHistory(False)
    op.Build()
    if not op.IsDone():
        raise StageError(f"{what}: OCCT boolean failed")
    return op.Shape()


def common_volume(a: TopoDS_Shape, b: TopoDS_Shape) -> float:
    """Volume (mm^3) of the intersection of two shapes (0 for disjoint ones)."""
    shape = _boolean(BRepAlgoAPI_Common(), [a], [b], "common")
    return volume_and_centre(shape, VOLUME_REL_ERROR)[0]


# --------------------------------------------------------------------------- fuse


def fuse_holders(splint: TopoDS_Shape, parts: Sequence[TopoDS_Shape],
                 cutters: Sequence[TopoDS_Shape]) -> TopoDS_Shape:
    """The splint fused with every holder part, then every cutter subtracted."""
    shape = _boolean(BRepAlgoAPI_Fuse(), [splint], list(parts), "fuse holders") if parts else splint
    if cutters:
        shape = _boolean(BRepAlgoAPI_Cut(), [shape], list(cutters), "cut holder holes")
    return shape


# --------------------------------------------------------------------------- split


@dataclass(frozen=True, eq=False)
class SplitResult:
    """The two parts of a split and what was removed between them (mm, mm^3).

    top, bottom: one solid each (OCCT shapes).
    gap_volume_mm3: material removed by the gap slab.
    dropped: per part, the volumes of the loose fragments dropped.
    seconds: wall time of the split.
    """

    top: TopoDS_Shape
    bottom: TopoDS_Shape
    gap_volume_mm3: float
    dropped: dict[str, list[float]] = field(default_factory=dict)
    seconds: float = 0.0


def _keep_largest(pieces: list[tuple[TopoDS_Shape, float]], name: str) -> tuple[TopoDS_Shape, list[float]]:
    """The largest piece and the volumes of the others; raises if an "other" is no crumb."""
    if not pieces:
        raise StageError(f"the split left nothing on the {name} side")
    pieces = sorted(pieces, key=lambda p: -p[1])
    main, rest = pieces[0], [v for _, v in pieces[1:]]
    if rest and max(rest) > MAX_FRAGMENT_FRACTION * main[1]:
        raise StageError(f"the split leaves {name} in {len(pieces)} pieces; the second is {max(rest):.1f} mm3 "
                         f"({100 * max(rest) / main[1]:.1f} % of the main one), too large to drop")
    return main[0], rest


def split(shape: TopoDS_Shape, plane: SplitPlane, gap_mm: float = 0.3) -> SplitResult:
    """Cut ``shape`` into top (+normal side) and bottom, removing a slab ``gap_mm`` thick.

    Each side keeps its largest solid; loose fragments (< 1 % of it) are
    dropped and reported. Raises :class:`StageError` when a side is empty or
    breaks into large pieces.
    """
    t0 = time.perf_counter()
    if gap_mm < 0:
        raise ValueError(f"gap_mm must be >= 0, got {gap_mm}")
    size = 2.0 * bbox_radius(shape, plane.point) + 10.0
    offsets = [0.5 * gap_mm, -0.5 * gap_mm] if gap_mm > 0 else [0.0]
    tools = [plane_face(plane, o, size) for o in offsets]
    pieces = solids_of(_boolean(BRepAlgoAPI_Splitter(), [shape], tools, "split"))
    sides: dict[str, list[tuple[TopoDS_Shape, float]]] = {"top": [], "bottom": []}
    gap_volume = 0.0
    for solid in pieces:
        vol, centre = volume_and_centre(solid, VOLUME_REL_ERROR)
        h = float(plane.signed_distance(centre))
        # A piece lies entirely between two cut planes, so its centre tells its side.
        if abs(h) < 0.5 * gap_mm:
            gap_volume += vol
        else:
            sides["top" if h > 0 else "bottom"].append((solid, vol))
    top, dropped_top = _keep_largest(sides["top"], "top")
    bottom, dropped_bottom = _keep_largest(sides["bottom"], "bottom")
    return SplitResult(top, bottom, gap_volume, {"top": dropped_top, "bottom": dropped_bottom},
                       time.perf_counter() - t0)


# --------------------------------------------------------------------------- coaxiality


def hole_axes_in(shape: Any, axis: tuple, radii: Sequence[float], near_mm: float,
                 tol_mm: float = 1e-3, reach_mm: float = 30.0) -> list[tuple]:
    """Axes of the cylindrical faces of ``shape`` (build123d or OCCT, or a :class:`FaceBoxes` of it)
    with one of ``radii`` whose axis lies within ``near_mm`` (and 1 degree) of ``axis`` (point, direction).

    Only faces whose bounding box comes within ``reach_mm`` of the axis point
    are looked at (a splint part has thousands of faces: give a :class:`FaceBoxes`
    when asking about several axes, so the boxes are made once).
    """
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.GeomAbs import GeomAbs_Cylinder

    index = shape if isinstance(shape, FaceBoxes) else FaceBoxes(shape)
    centre = np.asarray(axis[0], float)
    gap = np.maximum(np.maximum(index.boxes[:, :3] - centre, centre - index.boxes[:, 3:]), 0.0)
    found = []
    for k in np.flatnonzero(np.linalg.norm(gap, axis=1) <= reach_mm).tolist():
        surface = BRepAdaptor_Surface(index.faces[k])
        if surface.GetType() != GeomAbs_Cylinder:
            continue
        cylinder = surface.Cylinder()
        if not any(abs(cylinder.Radius() - r) <= tol_mm for r in radii):
            continue
        ax = cylinder.Axis()
        a = (tuple(ax.Location().Coord()), tuple(ax.Direction().Coord()))
        offset, angle = axis_deviation(axis, a)
        if offset < near_mm and angle < 1.0:
            found.append(a)
    return found


class FaceBoxes:
    """The faces of a shape (OCCT's order) and their bounding boxes ((n, 6) mm, as
    :func:`splintcad.parts.local_split.face_boxes`), made once for several look-ups."""

    def __init__(self, shape: Any):
        from OCP.TopAbs import TopAbs_FACE

        wrapped = shape.wrapped if hasattr(shape, "wrapped") else shape
        self.faces = subshapes(wrapped, TopAbs_FACE)
        self.boxes = face_boxes(self.faces).reshape(-1, 6)

    @classmethod
    def of(cls, faces: Sequence[TopoDS_Shape], boxes: np.ndarray) -> "FaceBoxes":
        """The faces with their boxes made already ((n, 6) mm, as :func:`face_boxes`)."""
        out = cls.__new__(cls)
        out.faces, out.boxes = list(faces), np.asarray(boxes, float).reshape(-1, 6)
        return out


def hole_radii(holder: Any) -> list[float]:
    """Radii (mm) of the holder template's cutter cylinders that lie on its hole axes."""
    import build123d as bd

    if holder.cutter is None:
        return []
    radii = set()
    for face in holder.cutter.faces():
        if face.geom_type != bd.GeomType.CYLINDER:
            continue
        ax = face.axis_of_rotation
        a = (tuple(ax.position), tuple(ax.direction))
        if any(axis_deviation(h, a)[0] < 1e-6 for h in holder.hole_axes):
            radii.add(round(float(face.radius), 6))
    return sorted(radii)


def coaxiality(top: Any, bottom: Any, hole_axis: tuple, radii: Sequence[float]) -> dict:
    """How well the two halves' holes line up with the placed hole axis (mm, degrees).

    Returns the largest offset/angle of any hole face of either half from the
    nominal axis, and between the halves' first hole faces; ``found`` counts
    hole faces per half (0 means the half lost its hole).
    """
    t = hole_axes_in(top, hole_axis, radii, near_mm=1.0)
    b = hole_axes_in(bottom, hole_axis, radii, near_mm=1.0)
    devs = [axis_deviation(hole_axis, a) for a in t + b]
    between = axis_deviation(t[0], b[0]) if t and b else (float("inf"), float("inf"))
    return {
        "found_top": len(t), "found_bottom": len(b),
        "max_offset_mm": max((d[0] for d in devs), default=float("inf")),
        "max_angle_deg": max((d[1] for d in devs), default=float("inf")),
        "between_halves_offset_mm": between[0], "between_halves_angle_deg": between[1],
    }
