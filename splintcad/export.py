"""Export of solids: STEP (mm, named parts), STL and 3MF from the B-rep, and weight.

Every writer goes through :func:`splintcad.io.atomic_path`: a file is either
complete and checked, or absent.

Tessellation uses an **absolute** chordal deflection in mm. build123d's and
cadquery's exporters pass a *relative* deflection to ``BRepMesh_IncrementalMesh``
(a fraction of each edge's size), which makes the STL accuracy depend on the
part's size; we mesh the shape ourselves with ``isRelative=False`` first.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from OCP.BRepMesh import BRepMesh_IncrementalMesh
from OCP.StlAPI import StlAPI_Writer

from .errors import StageError
from .io import atomic_path

PLA_DENSITY_G_CM3 = 1.24


def weight_g(volume_mm3: float, density_g_cm3: float = PLA_DENSITY_G_CM3) -> float:
    """Mass in grams of a solid of ``volume_mm3`` (1 cm^3 = 1000 mm^3), 100 % infill."""
    return float(volume_mm3) * 1e-3 * float(density_g_cm3)


def _labelled(shape_or_parts, default_label: str = "splint"):
    """A build123d shape to export: one labelled shape, or a Compound of labelled children.

    Accepts a build123d Shape (its ``label`` is kept, else ``default_label``), a
    mapping ``{label: shape}``, or a sequence of labelled shapes.
    """
    from build123d import Compound, Shape

    if isinstance(shape_or_parts, Shape):
        if not shape_or_parts.label:
            shape_or_parts.label = default_label
        return shape_or_parts
    items = list(shape_or_parts.items()) if isinstance(shape_or_parts, Mapping) else \
        [(p.label, p) for p in shape_or_parts]
    if not items:
        raise ValueError("nothing to export")
    children = []
    for label, part in items:
        if not label:
            raise ValueError("every part of an assembly needs a label")
        part.label = str(label)
        children.append(part)
    assembly = Compound(children=children)
    assembly.label = default_label
    return assembly


def export_step(shape_or_parts, path: str | os.PathLike, *, label: str = "splint") -> Path:
    """Write STEP (AP214, millimetres) with part names kept.

    ``shape_or_parts``: a build123d Shape, or ``{label: shape}`` / a sequence of
    labelled shapes (e.g. ``top`` and ``bottom``), written as an assembly whose
    product names are the labels. The timestamp is fixed so the same shape gives
    the same file.
    """
    from build123d import Unit
    from build123d import export_step as b3d_export_step

    obj = _labelled(shape_or_parts, label)
    path = Path(path)
    with atomic_path(path) as tmp:
        if not b3d_export_step(obj, str(tmp), unit=Unit.MM, timestamp="2021-03-01T00:00:00"):
            raise StageError(f"{path}: STEP writer failed")
    return path


def _mesh_absolute(shape, deflection_mm: float, angular_deflection_deg: float) -> None:
    """Triangulate the B-rep in place with an absolute chordal deflection (mm)."""
    if not deflection_mm > 0:
        raise ValueError(f"deflection_mm must be > 0, got {deflection_mm}")
    mesher = BRepMesh_IncrementalMesh(shape.wrapped, float(deflection_mm), False,
                                      math.radians(angular_deflection_deg), True)
    mesher.Perform()
    if not mesher.IsDone():
        raise StageError("BRepMesh_IncrementalMesh failed")


def export_stl(shape, path: str | os.PathLike, deflection_mm: float = 0.05,
               angular_deflection_deg: float = 30.0) -> Path:
    """Write a binary STL tessellated from the B-rep; checked watertight before the rename.

    Args:
        shape: build123d Shape (a Part from :func:`splintcad.solid.build_solid`).
        deflection_mm: absolute chordal deflection (largest distance between a
            triangle and the true surface), mm.
        angular_deflection_deg: largest angle between neighbouring triangles'
            normals. The 30 degree default leaves ``deflection_mm`` in control
            for 2 mm bars (0.05 mm needs about 14 segments per circle, 26
            degrees); 15 degrees would override it.

    Raises :class:`StageError` (and writes nothing) when the mesh is not
    watertight, or its volume differs from the B-rep's by more than the
    deflection allows (1.1 x deflection x area + 0.1 %).
    """
    import trimesh

    _mesh_absolute(shape, deflection_mm, angular_deflection_deg)
    path = Path(path)
    with atomic_path(path) as tmp:
        writer = StlAPI_Writer()
        writer.ASCIIMode = False
        if not writer.Write(shape.wrapped, str(tmp)):
            raise StageError(f"{path}: STL writer failed")
        # STL stores loose triangles; merging equal vertices (BRepMesh shares the
        # nodes of every edge between its two faces) must give a closed surface.
        # BRepMesh leaves a few zero-area triangles at sphere poles, which would
        # make edges used four times: drop them, then check and rewrite.
        mesh = trimesh.load(tmp, file_type="stl", process=True)
        mesh.update_faces(mesh.nondegenerate_faces())
        mesh.remove_unreferenced_vertices()
        if not mesh.is_watertight:
            mesh.merge_vertices(digits_vertex=5)  # 1e-5 mm: float32 round-off only
            mesh.update_faces(mesh.nondegenerate_faces())
        if not mesh.is_watertight:
            raise StageError(f"{path}: tessellation is not watertight")
        # Facets lie within deflection_mm of the surface, so the volumes may
        # differ by at most about deflection x area; more means lost pieces.
        brep_volume = shape.volume
        allowed = 1.1 * deflection_mm * mesh.area + 1e-3 * brep_volume
        if abs(mesh.volume - brep_volume) > allowed:
            raise StageError(f"{path}: mesh volume {mesh.volume:.1f} mm3 vs B-rep {brep_volume:.1f} mm3")
        mesh.export(tmp, file_type="stl")
    return path


def export_3mf(shape_or_parts, path: str | os.PathLike, deflection_mm: float = 0.05,
               angular_deflection_deg: float = 30.0) -> Path:
    """Write 3MF (mm) through build123d's Mesher, one mesh object per labelled part.

    The shapes are triangulated first with the absolute ``deflection_mm``; the
    Mesher is then called with a coarse relative deflection so it keeps that
    (finer) triangulation instead of making its own relative one.
    """
    from build123d import Mesher, Shape

    obj = _labelled(shape_or_parts)
    parts: Sequence[Shape] = list(obj.children) if obj.children else [obj]
    path = Path(path)
    with atomic_path(path) as tmp:
        mesher = Mesher()
        for part in parts:
            _mesh_absolute(part, deflection_mm, angular_deflection_deg)
            mesher.add_shape(part, linear_deflection=1.0, angular_deflection=math.radians(angular_deflection_deg),
                             part_number=part.label or None)
        mesher.write(str(tmp))
    return path
