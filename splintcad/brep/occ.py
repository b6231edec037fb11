"""OCCT helpers shared by the B-rep modules: compounds, sub-shapes, volume, validity, BRep text and binary, fuse.

They run in worker processes too, so they are plain module-level functions.
Lengths in mm, volumes in mm^3.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Sequence

import numpy as np
from OCP.BRep import BRep_Builder
from OCP.BRepAlgoAPI import BRepAlgoAPI_Fuse
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepGProp import BRepGProp
from OCP.BinTools import BinTools
from OCP.BRepTools import BRepTools
from OCP.GProp import GProp_GProps
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_SOLID, TopAbs_WIRE
from OCP.TopExp import TopExp_Explorer
from OCP.TopoDS import TopoDS, TopoDS_Compound, TopoDS_Shape
from OCP.TopTools import TopTools_ListOfShape

from ..errors import StageError


def to_brep(shape: TopoDS_Shape) -> bytes:
    """BRep text of a shape. (OCCT's binary format fails to read back through Python streams;
    :func:`to_binary` goes through a file.)"""
    buf = io.BytesIO()
    BRepTools.Write_s(shape, buf)
    return buf.getvalue()


def from_brep(data: bytes) -> TopoDS_Shape:
    shape = TopoDS_Shape()
    BRepTools.Read_s(shape, io.BytesIO(data), BRep_Builder())
    return shape


_SCRATCH = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
"""Where :func:`to_binary` and :func:`from_binary` put their scratch files: memory where there is one."""


def to_binary(shape: TopoDS_Shape) -> bytes:
    """OCCT's binary BRep of a shape (BinTools): exact doubles, 2-3x faster to write and read than
    BRep text. It goes through a scratch file: reading it back from a Python stream fails
    (``BinTools_ShapeSet::ReadGeometry``)."""
    fd, path = tempfile.mkstemp(suffix=".bbrep", dir=_SCRATCH)
    os.close(fd)
    try:
        BinTools.Write_s(shape, path)
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.unlink(path)


def from_binary(data: bytes) -> TopoDS_Shape:
    """The shape of :func:`to_binary`'s bytes."""
    fd, path = tempfile.mkstemp(suffix=".bbrep", dir=_SCRATCH)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        shape = TopoDS_Shape()
        BinTools.Read_s(shape, path)
        return shape
    finally:
        os.unlink(path)


_DOWNCAST = {TopAbs_SOLID: TopoDS.Solid_s, TopAbs_SHELL: TopoDS.Shell_s, TopAbs_FACE: TopoDS.Face_s,
             TopAbs_WIRE: TopoDS.Wire_s, TopAbs_EDGE: TopoDS.Edge_s}


def compound(shapes) -> TopoDS_Compound:
    """An OCCT compound of the shapes, in their order."""
    comp, builder = TopoDS_Compound(), BRep_Builder()
    builder.MakeCompound(comp)
    for s in shapes:
        builder.Add(comp, s)
    return comp


def subshapes(shape: TopoDS_Shape, kind) -> list:
    """The sub-shapes of one kind (``TopAbs_SOLID``, ``_SHELL``, ``_FACE``, ``_WIRE`` or ``_EDGE``),
    downcast, in OCCT's (deterministic) traversal order."""
    cast = _DOWNCAST[kind]
    ex, out = TopExp_Explorer(shape, kind), []
    while ex.More():
        out.append(cast(ex.Current()))
        ex.Next()
    return out


def solids_of(shape: TopoDS_Shape) -> list[TopoDS_Shape]:
    """The solids of a shape, in OCCT's (deterministic) traversal order."""
    return subshapes(shape, TopAbs_SOLID)


def volume_and_centre(shape: TopoDS_Shape, rel_error: float | None = None) -> tuple[float, np.ndarray]:
    """Volume (mm^3) and centre of mass (mm) of a shape.

    ``rel_error``: integrate adaptively to that relative error instead of by
    OCCT's fixed Gauss rule: faster on faces with high-degree pcurves, to that bound.
    """
    props = GProp_GProps()
    if rel_error is None:
        BRepGProp.VolumeProperties_s(shape, props)
    else:
        BRepGProp.VolumeProperties_s(shape, props, rel_error)
    c = props.CentreOfMass()
    return props.Mass(), np.array([c.X(), c.Y(), c.Z()])


def is_valid(shape: TopoDS_Shape) -> bool:
    """OCCT's BRepCheck verdict on a shape (checked in parallel threads)."""
    return bool(BRepCheck_Analyzer(shape, True, True).IsValid())


def fuse(shapes: Sequence[TopoDS_Shape], fuzzy: float = 0.0, parallel: bool = False) -> TopoDS_Shape:
    """One batched ``BRepAlgoAPI_Fuse`` of all shapes; raises on an OCCT error."""
    if len(shapes) == 1:
        return shapes[0]
    args, tools = TopTools_ListOfShape(), TopTools_ListOfShape()
    args.Append(shapes[0])
    for s in shapes[1:]:
        tools.Append(s)
    op = BRepAlgoAPI_Fuse()
    op.SetArguments(args)
    op.SetTools(tools)
    op.SetRunParallel(parallel)
    if fuzzy > 0:
        op.SetFuzzyValue(fuzzy)
    op.Build()
    if not op.IsDone():  # false whenever the algorithm reported an error
        raise StageError("BRepAlgoAPI_Fuse failed")
    return op.Shape()
