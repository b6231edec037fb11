"""Export of solids: STEP (mm, named parts), STL and 3MF from the B-rep, and weight.

Every writer goes through :func:`splintcad.io.atomic_path`: a file is either
complete and checked, or absent.

Tessellation uses an **absolute** chordal deflection in mm. build123d's and
cadquery's exporters pass a *relative* deflection to ``BRepMesh_IncrementalMesh``
(a fraction of each edge's size), which makes the STL accuracy depend on the
part's size; we mesh the shape ourselves with ``isRelative=False`` first.
"""

from __future__ import annotations

import ctypes
import hashlib
import io
import itertools
import math
import multiprocessing
import os
import re
import struct
import uuid
import zipfile
from collections.abc import Iterator, Mapping
from concurrent.futures import as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import trimesh
from OCP.BRepMesh import BRepMesh_IncrementalMesh
from OCP.IMeshTools import IMeshTools_Parameters

from . import __version__
from .brep.occ import compound, subshapes
from .brep.workers import default_workers, fork_pool
from .errors import StageError
from .io import atomic_path
from .lattice.lattice import edge_loops
from .params import PLA_DENSITY_G_CM3, STL_DEFLECTION_MM

SEAM_JOIN_MM = 1e-6  # nodes this close on a seam or at a B-rep vertex are one point
CRACK_MAX_EDGES = 40  # boundary loops up to this size may be T-junction cracks

# A whole NEXT_ASSEMBLY_USAGE_OCCURRENCE entity: OCCT numbers its id from a counter that lasts as long
# as the process and wraps the entity's line by the id's length, so both are normalised.
_ASSEMBLY_OCCURRENCE = re.compile(rb"NEXT_ASSEMBLY_USAGE_OCCURRENCE\('\d+'(.*?;)", re.S)


def weight_g(volume_mm3: float, density_g_cm3: float = PLA_DENSITY_G_CM3) -> float:
    """Mass in grams of a solid of ``volume_mm3`` (1 cm^3 = 1000 mm^3), 100 % infill."""
    return float(volume_mm3) * 1e-3 * float(density_g_cm3)


#: Display colour (r, g, b in 0..1) of each named part in STEP and 3MF files.
PART_COLOURS = {"top": (0.85, 0.55, 0.2), "bottom": (0.3, 0.55, 0.85), "splint": (0.8, 0.8, 0.8)}
_DEFAULT_COLOUR = (0.7, 0.7, 0.7)


def _named_solids(shape_or_parts, default_label: str) -> list[tuple[str, object]]:
    """``[(label, TopoDS_Shape)]`` of what to export, each shape a solid when it holds exactly one.

    A part wrapped in a one-solid compound (build123d's ``Part``) is unwrapped,
    so the file has no nameless level between the part's name and its solid.
    """
    from build123d import Shape
    from OCP.TopAbs import TopAbs_SOLID


    if isinstance(shape_or_parts, Shape):
        items = [(shape_or_parts.label or default_label, shape_or_parts)]
    elif isinstance(shape_or_parts, Mapping):
        items = list(shape_or_parts.items())
    else:
        items = [(p.label, p) for p in shape_or_parts]
    if not items:
        raise ValueError("nothing to export")
    out = []
    for label, part in items:
        if not label:
            raise ValueError("every part of an assembly needs a label")
        wrapped = part.wrapped if hasattr(part, "wrapped") else part
        solids = subshapes(wrapped, TopAbs_SOLID)
        out.append((str(label), solids[0] if len(solids) == 1 else wrapped))
    return out


def export_step(shape_or_parts, path: str | os.PathLike, *, label: str = "splint",
                colours: Mapping[str, tuple[float, float, float]] | None = None) -> Path:
    """Write STEP (AP214, millimetres): an assembly ``label`` of named, coloured parts.

    ``shape_or_parts``: a build123d Shape (one part named by its ``label``, else
    ``label``), or ``{name: shape}`` / a sequence of labelled shapes (e.g.
    ``top`` and ``bottom``). Several parts become the assembly ``label`` whose
    children are the parts themselves (each product's shape is its solid, no
    nameless level between), coloured from ``colours`` (default
    :data:`PART_COLOURS`). The header's originating system names splintcad and
    its version. Edges are written as 3D curves without pcurves. The same shapes give the same file: the timestamp is fixed,
    and the assembly occurrences, which OCCT numbers from a counter that lasts
    as long as the process, are numbered 1, 2, ... in the file.
    """
    from OCP.APIHeaderSection import APIHeaderSection_MakeHeader
    from OCP.IFSelect import IFSelect_ReturnStatus
    from OCP.Interface import Interface_Static
    from OCP.Message import Message, Message_Gravity
    from OCP.Quantity import Quantity_Color, Quantity_TOC_RGB
    from OCP.STEPCAFControl import STEPCAFControl_Controller, STEPCAFControl_Writer
    from OCP.STEPControl import STEPControl_Controller, STEPControl_StepModelType
    from OCP.TCollection import TCollection_ExtendedString, TCollection_HAsciiString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDF import TDF_LabelSequence
    from OCP.TDocStd import TDocStd_Document
    from OCP.XCAFApp import XCAFApp_Application
    from OCP.XCAFDoc import XCAFDoc_ColorType, XCAFDoc_DocumentTool
    from OCP.XSControl import XSControl_WorkSession


    colours = {**PART_COLOURS, **(colours or {})}
    named = _named_solids(shape_or_parts, label)
    doc = TDocStd_Document(TCollection_ExtendedString("XmlOcaf"))
    app = XCAFApp_Application.GetApplication_s()
    app.NewDocument(TCollection_ExtendedString("MDTV-XCAF"), doc)
    app.InitDocument(doc)
    XCAFDoc_DocumentTool.SetLengthUnit_s(doc, 0.001)
    shapes = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    colour_tool = XCAFDoc_DocumentTool.ColorTool_s(doc.Main())

    def name(node, text: str) -> None:
        TDataStd_Name.Set_s(node, TCollection_ExtendedString(text))

    def colour(node, text: str) -> None:
        r, g, b = colours.get(text, _DEFAULT_COLOUR)
        colour_tool.SetColor(node, Quantity_Color(r, g, b, Quantity_TOC_RGB), XCAFDoc_ColorType.XCAFDoc_ColorSurf)

    if len(named) == 1:
        node = shapes.AddShape(named[0][1], False)
        name(node, named[0][0])
        colour(node, named[0][0])
    else:
        # The assembly is added as one compound of the parts (made an
        # assembly by XCAF), each part then found, named and coloured.
        assembly = shapes.AddShape(compound([shape for _, shape in named]), True)
        name(assembly, label)
        for part_name, shape in named:
            node = shapes.FindShape(shape, False)
            name(node, part_name)
            colour(node, part_name)
        components = TDF_LabelSequence()
        shapes.GetComponents_s(assembly, components)
        for i, (part_name, _shape) in enumerate(named):
            name(components.Value(i + 1), part_name)
    shapes.UpdateAssemblies()

    for printer in Message.DefaultMessenger_s().Printers():
        printer.SetTraceLevel(Message_Gravity.Message_Fail)
    STEPCAFControl_Controller.Init_s()
    STEPControl_Controller.Init_s()
    writer = STEPCAFControl_Writer(XSControl_WorkSession(), False)
    writer.SetColorMode(True)
    writer.SetNameMode(True)
    writer.SetLayerMode(False)
    header = APIHeaderSection_MakeHeader(writer.Writer().Model())
    header.SetName(TCollection_HAsciiString(label))
    header.SetTimeStamp(TCollection_HAsciiString("2021-03-01T00:00:00"))
    header.SetOriginatingSystem(TCollection_HAsciiString(f"splintcad {__version__}"))
    header.SetAuthorisation(TCollection_HAsciiString(f"splintcad {__version__}"))
    header.SetAuthorValue(1, TCollection_HAsciiString("splintcad"))
    header.SetOrganizationValue(1, TCollection_HAsciiString("splintcad"))
    header.SetDescriptionValue(1, TCollection_HAsciiString(
        f"{label}: {', '.join(n for n, _ in named)} (splintcad {__version__})"))
    Interface_Static.SetCVal_s("write.step.unit", "MM")
    # Edges as 3D curves only, no pcurves (the 2D curves on each face, which a reader rebuilds): a
    # third of the file and half the writing time on a splint's thousands of intersection edges.
    Interface_Static.SetIVal_s("write.surfacecurve.mode", 0)
    writer.Transfer(doc, STEPControl_StepModelType.STEPControl_AsIs)
    path = Path(path)
    with atomic_path(path) as tmp:
        if writer.Write(str(tmp)) != IFSelect_ReturnStatus.IFSelect_RetDone:
            raise StageError(f"{path}: STEP writer failed")
        tmp.write_bytes(order_styles(renumber_occurrences(tmp.read_bytes())))
    return path


_STYLE_BLOCK = re.compile(rb"^#\d+ = MECHANICAL_DESIGN_GEOMETRIC_PRESENTATION_REPRESENTATION", re.M)
_ENTITY = re.compile(rb"^#(\d+) =", re.M)


def order_styles(step: bytes) -> bytes:
    """STEP text with its colour style blocks in a fixed order.

    OCCT's writer emits one block per coloured shape (a presentation
    representation, its styled item and the style entities under it, to the
    end of the data section) in the order of a map keyed by shape addresses,
    which differ from process to process. Each block is put on one line per
    entity, the blocks are sorted by their text with their own ids made
    relative, and renumbered from the first block's id, so the same parts give
    the same file in any process.
    """
    starts = [m.start() for m in _STYLE_BLOCK.finditer(step)]
    if len(starts) < 2:
        return step
    end = step.index(b"ENDSEC;", starts[-1])
    blocks = []
    for a, b in zip(starts, starts[1:] + [end]):
        text = re.sub(rb"\r?\n[ \t]*", b"", step[a:b]).replace(b";#", b";\n#") + b"\n"
        own = [int(i) for i in _ENTITY.findall(text)]
        rel = {i: k for k, i in enumerate(own)}
        key = re.sub(rb"#(\d+)", lambda m: b"@%d" % rel[int(m.group(1))] if int(m.group(1)) in rel
                     else m.group(0), text)
        blocks.append((key, own, text))
    blocks.sort(key=lambda b: b[0])
    next_id = min(min(own) for _, own, _ in blocks)
    out = []
    for _, own, text in blocks:
        new = {i: next_id + k for k, i in enumerate(own)}
        next_id += len(own)
        out.append(re.sub(rb"#(\d+)", lambda m: b"#%d" % new.get(int(m.group(1)), int(m.group(1))), text))
    return step[:starts[0]] + b"".join(out) + step[end:]


def renumber_occurrences(step: bytes) -> bytes:
    """STEP text with its assembly occurrences numbered 1, 2, ... and each on one line, whatever
    OCCT's process-wide counter had reached (so the same parts give the same file)."""
    number = itertools.count(1)
    return _ASSEMBLY_OCCURRENCE.sub(
        lambda m: b"NEXT_ASSEMBLY_USAGE_OCCURRENCE('%d'" % next(number) + re.sub(rb"\r?\n", b"", m.group(1)), step)


def _mesh_absolute(shape, deflection_mm: float, angular_deflection_deg: float, parallel: bool = False) -> int:
    """Triangulate the B-rep in place with an absolute chordal deflection (mm); returns the number
    of faces BRepMesh left without triangulation.

    The deflection is checked inside every face, not only on free-form ones
    (``EnableControlSurfaceDeflectionAllSurfaces``): on spheres BRepMesh
    otherwise keeps its first grid, and a 3 mm trimmed sphere's facets came out
    0.12 mm off at 0.05 mm. ``parallel`` meshes the faces in OCCT's threads
    (the same triangulation).

    BRepMesh leaves a face bare when it cannot mesh it: a sliver a boolean
    leaves, e.g. a bar's cylinder between its seam and two curves where the
    split plane and a holder meet it (5.6 um long, area 1.5e-7 mm^2), or a
    sliver of a countersink's cone. :func:`brep_mesh` fills such a face from
    the nodes its neighbours gave its edges. (Meshing it again on its own
    gives its edges nodes of its own, which leaves cracks.)
    """
    from OCP.BRep import BRep_Tool
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopLoc import TopLoc_Location

    if not deflection_mm > 0:
        raise ValueError(f"deflection_mm must be > 0, got {deflection_mm}")
    wrapped = getattr(shape, "wrapped", shape)
    params = IMeshTools_Parameters()
    params.Deflection = float(deflection_mm)
    params.Angle = math.radians(angular_deflection_deg)
    params.Relative = False
    params.InParallel = bool(parallel)
    params.EnableControlSurfaceDeflectionAllSurfaces = True
    # The constructor meshes the shape (a further Perform() would only check it all again).
    mesher = BRepMesh_IncrementalMesh(wrapped, params)
    if not mesher.IsDone():
        raise StageError("BRepMesh_IncrementalMesh failed")
    return sum(BRep_Tool.Triangulation_s(f, TopLoc_Location()) is None for f in subshapes(wrapped, TopAbs_FACE))


def brep_mesh(shape, return_face_ids: bool = False, fill_tolerance_mm: float | None = None):
    """(vertices mm, triangles[, B-rep face index of each triangle]) of a meshed B-rep, stitched by its topology.

    Each face's triangulation is joined to its neighbours through the nodes
    they share on every B-rep edge (``Poly_PolygonOnTriangulation``), seam
    edges join a face to itself, and the nodes of a degenerate (pole) edge
    become one vertex. Nothing is merged by position, so two surfaces that
    merely touch stay separate and a closed result means the B-rep's own
    shell is closed. Call :func:`_mesh_absolute` first. The faces' nodes and
    triangles are read in bulk (:func:`triangulation_arrays`); the edges'
    polygons one edge at a time (a few nodes each).

    A face BRepMesh left bare (a sliver, see :func:`_mesh_absolute`) is, with
    ``fill_tolerance_mm``, filled with triangles on the nodes its neighbours gave its
    edges (:func:`_fill_bare_face`), which must lie within ``fill_tolerance_mm`` of its
    surface; without it, or when it has holes, it raises :class:`StageError`.
    """
    from OCP.BRep import BRep_Tool
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_REVERSED
    from OCP.TopExp import TopExp
    from OCP.TopLoc import TopLoc_Location
    from OCP.TopTools import TopTools_IndexedMapOfShape
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    edge_ids = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_EDGE, edge_ids)
    edge_nodes: dict[int, list[int]] = {}  # edge index -> global vertex ids along it
    points: list[np.ndarray] = []
    triangles: list[np.ndarray] = []
    face_of: list[np.ndarray] = []
    n_global = 0
    corners: list[int] = []  # global ids at the ends of edge polygons (B-rep vertices)
    bare: list[tuple[int, object]] = []  # faces BRepMesh left without triangles
    meshed = []
    for face_index, face in enumerate(subshapes(shape, TopAbs_FACE)):
        loc = TopLoc_Location()
        tri = BRep_Tool.Triangulation_s(face, loc)
        if tri is None:
            if fill_tolerance_mm is None:
                raise StageError("a face has no triangulation: mesh the shape first")
            bare.append((face_index, face))
            continue
        meshed.append((face_index, face, loc, tri))
    arrays = triangulation_arrays([tri for _, _, _, tri in meshed])
    for k, (face_index, face, loc, tri) in enumerate(meshed):
        xyz, tris = arrays[k]
        if not loc.IsIdentity():
            node, trsf = tri.Node, loc.Transformation()
            xyz = np.array([node(i).Transformed(trsf).Coord() for i in range(1, tri.NbNodes() + 1)], float)
        # The edges' nodes are mapped in plain lists: a face has a few short polygons, too small for
        # numpy calls to pay; the face's new vertices are taken from xyz in one step after.
        l2g = [-1] * len(xyz)
        new_nodes: list[int] = []  # local index of each new global vertex, in id order
        seam_nodes: list[int] = []
        for edge in subshapes(face, TopAbs_EDGE):
            poly = BRep_Tool.PolygonOnTriangulation_s(edge, tri, loc)
            if poly is None:
                raise StageError("an edge has no polygon on its face's triangulation")
            pnode = poly.Node
            local = [pnode(i) - 1 for i in range(1, poly.NbNodes() + 1)]
            key = edge_ids.FindIndex(edge)
            if BRep_Tool.Degenerated_s(edge):
                if key not in edge_nodes:
                    edge_nodes[key] = [n_global]
                    new_nodes.append(local[0])
                    n_global += 1
                ids = edge_nodes[key][:1] * len(local)  # a pole: all its nodes one vertex
            elif key in edge_nodes and len(edge_nodes[key]) == len(local):
                ids = edge_nodes[key]
            else:
                ids = [l2g[k] for k in local]  # a node may already be on another edge (a corner)
                for i, g in enumerate(ids):
                    if g < 0:
                        ids[i] = n_global
                        new_nodes.append(local[i])
                        n_global += 1
                edge_nodes[key] = ids
            for k, g in zip(local, ids):
                l2g[k] = g
            corners += (ids[0], ids[-1])
            if BRep_Tool.IsClosed_s(edge, face):
                seam_nodes += local
        points.append(xyz[np.array(new_nodes, dtype=np.int64)])
        local_to_global = np.array(l2g, dtype=np.int64)
        # A seam edge bounds its face twice; OCCT gives one of its two polygons
        # here, so the nodes of the other side are still unmapped: they sit at
        # the same points as the mapped side (to round-off), join them.
        if seam_nodes:
            mapped = np.unique(np.array(seam_nodes, dtype=np.int64))
            loose = np.flatnonzero(local_to_global < 0)
            if len(loose) and len(mapped):
                dist, nearest = cKDTree(xyz[mapped]).query(xyz[loose])
                on_seam = dist < SEAM_JOIN_MM
                local_to_global[loose[on_seam]] = local_to_global[mapped[nearest[on_seam]]]
        inner = local_to_global < 0
        local_to_global[inner] = np.arange(n_global, n_global + inner.sum())
        points.append(xyz[inner])
        n_global += int(inner.sum())
        if face.Orientation() == TopAbs_REVERSED:
            tris = tris[:, ::-1]
        triangles.append(local_to_global[tris])
        face_of.append(np.full(len(tris), face_index))
    fills = []
    for face_index, face in bare:  # after all others: their edges have nodes now
        loop = []
        for edge, forward in _wire_edges(face):
            key = edge_ids.FindIndex(edge)
            if key not in edge_nodes:  # an edge no meshed face shares: its two ends
                ends_xyz = np.array([BRep_Tool.Pnt_s(v).Coord() for v in _edge_ends(edge)])
                edge_nodes[key] = [n_global, n_global + 1]
                points.append(ends_xyz)
                n_global += 2
                corners += edge_nodes[key]
            ids = edge_nodes[key] if forward else edge_nodes[key][::-1]
            loop.extend(ids[:-1])
        fills.append((face_index, face, np.array(loop, dtype=np.int64)))
    vertices = np.vstack(points) if points else np.zeros((0, 3))
    for face_index, face, loop in fills:
        tris = _fill_bare_face(face, vertices, loop, float(fill_tolerance_mm))
        triangles.append(tris)
        face_of.append(np.full(len(tris), face_index))
    faces_out = np.vstack(triangles) if triangles else np.zeros((0, 3), dtype=np.int64)
    # Edges reached from different faces get their own ids, so one B-rep vertex
    # (where edges meet) can have several: join polygon ends at the same point.
    ends = np.unique(np.array(corners, dtype=np.int64))
    pairs = cKDTree(vertices[ends]).query_pairs(SEAM_JOIN_MM, output_type="ndarray")
    if len(pairs):
        graph = coo_matrix((np.ones(len(pairs)), (ends[pairs[:, 0]], ends[pairs[:, 1]])),
                           shape=(len(vertices), len(vertices)))
        _, label = connected_components(graph, directed=False)
        first = np.full(label.max() + 1, -1)
        first[label[::-1]] = np.arange(len(label))[::-1]  # smallest id of each group
        faces_out = first[label][faces_out]
    # Fans at sphere poles and slivers on seams collapse to repeated indices: drop them.
    keep = ~_repeated_vertex(faces_out)
    if fills:
        # A fill is wound to use each edge it shares with its neighbours the other way round.
        ids = np.concatenate(face_of)
        for face_index, _face, _loop in fills:
            mine = keep & (ids == face_index)
            if not mine.any():
                continue
            directed = faces_out[~mine & keep][:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
            own = faces_out[mine][:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
            n = len(vertices)
            others = directed[:, 0] * n + directed[:, 1]
            same = np.isin(own[:, 0] * n + own[:, 1], others).sum()
            opposite = np.isin(own[:, 1] * n + own[:, 0], others).sum()
            if same > opposite:
                faces_out[mine] = faces_out[mine][:, ::-1]
    if return_face_ids:
        ids = np.concatenate(face_of) if face_of else np.zeros(0, dtype=np.int64)
        return vertices, faces_out[keep], ids[keep]
    return vertices, faces_out[keep]


def triangulation_arrays(triangulations) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per ``Poly_Triangulation``, (nodes (n, 3) float64 mm, triangles (m, 3) int64, from 0), as stored
    (no location applied).

    OCCT hands out one node and one triangle per call, which costs about
    0.5 s on a splint part's 80 000 triangles. Its binary shape format
    (``BinTools``) writes the triangulations as plain arrays, so they are
    written that way (each on a face of its own in a compound, so in this
    order) and read back with numpy: the same doubles and indices. When the
    stream is not as expected (another format version, a triangulation with
    normals, counts that do not match), the nodes are read one by one instead.
    """
    from OCP.BinTools import BinTools_ShapeSet
    from OCP.BRep import BRep_Builder
    from OCP.TopoDS import TopoDS_Compound, TopoDS_Face

    triangulations = list(triangulations)
    out = None
    if triangulations:
        builder, holder = BRep_Builder(), TopoDS_Compound()
        builder.MakeCompound(holder)
        for tri in triangulations:
            face = TopoDS_Face()
            builder.MakeFace(face, tri)
            builder.Add(holder, face)
        shape_set = BinTools_ShapeSet()
        shape_set.SetWithTriangles(True)
        shape_set.Add(holder)
        if int(shape_set.FormatNb()) == _BINTOOLS_FORMAT:
            stream = io.BytesIO()
            shape_set.WriteTriangulation(stream)
            out = _read_triangulations(stream.getvalue(), triangulations)
    if out is None:
        out = []
        for tri in triangulations:
            node, triangle = tri.Node, tri.Triangle
            out.append((np.array([node(i).Coord() for i in range(1, tri.NbNodes() + 1)], float).reshape(-1, 3),
                        np.array([triangle(i).Get() for i in range(1, tri.NbTriangles() + 1)],
                                 np.int64).reshape(-1, 3) - 1))
    return out


#: The ``BinTools`` format version whose triangulation records :func:`_read_triangulations` reads.
_BINTOOLS_FORMAT = 4


def _read_triangulations(data: bytes, triangulations: list) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """The arrays of ``BinTools_ShapeSet::WriteTriangulation``'s records (format 4, little-endian:
    int32 nodes, int32 triangles, uint8 has-UV, uint8 has-normals, float64 deflection, nodes
    3 x float64 each, UV 2 x float64 each, triangles 3 x int32 each), or None when ``data`` is
    not that or does not match ``triangulations``' counts."""
    head = f"Triangulations {len(triangulations)}\n".encode()
    if not data.startswith(head):
        return None
    at, out = len(head), []
    for tri in triangulations:
        if at + 18 > len(data):
            return None
        n_nodes, n_tris, has_uv, has_normals = struct.unpack_from("<iiBB", data, at)
        if has_normals or n_nodes != tri.NbNodes() or n_tris != tri.NbTriangles():
            return None
        at += 18  # the header and the deflection
        end = at + 24 * n_nodes + (16 * n_nodes if has_uv else 0) + 12 * n_tris
        if end > len(data):
            return None
        nodes = np.frombuffer(data, "<f8", 3 * n_nodes, at).reshape(-1, 3)
        tris = np.frombuffer(data, "<i4", 3 * n_tris, end - 12 * n_tris).reshape(-1, 3)
        at = end
        out.append((nodes.astype(float), tris.astype(np.int64) - 1))
    return out if at == len(data) else None


def _wire_edges(face) -> list[tuple[object, bool]]:
    """The edges of a face's one wire in order, each with True when it runs forwards along it."""
    from OCP.BRepTools import BRepTools_WireExplorer
    from OCP.TopAbs import TopAbs_FORWARD, TopAbs_WIRE
    from OCP.TopoDS import TopoDS

    wires = subshapes(face, TopAbs_WIRE)
    if len(wires) != 1:
        raise StageError(f"a face with {len(wires)} wires has no triangulation")
    out = []
    explorer = BRepTools_WireExplorer(TopoDS.Wire_s(wires[0]), TopoDS.Face_s(face))
    while explorer.More():
        edge = explorer.Current()
        out.append((edge, explorer.Orientation() == TopAbs_FORWARD))
        explorer.Next()
    return out


def _edge_ends(edge) -> tuple:
    from OCP.TopExp import TopExp

    return TopExp.FirstVertex_s(edge), TopExp.LastVertex_s(edge)


def _fill_bare_face(face, vertices: np.ndarray, loop: np.ndarray, tolerance_mm: float) -> np.ndarray:
    """(k, 3) triangles on the boundary loop (global vertex ids) of a face BRepMesh left bare:
    the loop projected on its mean plane and triangulated (constrained Delaunay, shapely; a fan
    when that fails). Raises :class:`StageError` when their centroids and edge midpoints lie
    farther than ``tolerance_mm`` from the face's surface (a large face, not a sliver)."""
    import shapely
    from OCP.BRep import BRep_Tool
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Pnt

    loop = loop[np.r_[True, loop[1:] != loop[:-1]]]
    if len(loop) > 1 and loop[0] == loop[-1]:
        loop = loop[:-1]
    if len(loop) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    p = vertices[loop]
    tris = None
    if len(loop) > 3:
        # Newell's normal of the loop and a basis of its plane.
        normal = np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)
        normal /= max(float(np.linalg.norm(normal)), 1e-300)
        u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        xy = np.stack([(p - p[0]) @ u, (p - p[0]) @ np.cross(normal, u)], axis=1)
        index = {tuple(q): k for k, q in enumerate(xy.tolist())}
        try:
            polygon = shapely.Polygon(xy)
            if polygon.is_valid and len(index) == len(loop):
                found = [[index[tuple(q)] for q in np.asarray(t.exterior.coords)[:3].tolist()]
                         for t in shapely.get_parts(shapely.constrained_delaunay_triangles(polygon))]
                tris = np.array(found, dtype=np.int64).reshape(-1, 3) if found else None
        except (KeyError, shapely.errors.GEOSException):
            tris = None
    if tris is None:
        k = np.arange(1, len(loop) - 1)
        tris = np.stack([np.zeros_like(k), k, k + 1], axis=1)
    q = p[tris]
    samples = np.concatenate([q.mean(axis=1), 0.5 * (q + np.roll(q, -1, axis=1)).reshape(-1, 3)])
    surface = BRep_Tool.Surface_s(face)
    worst = 0.0
    for point in samples.tolist():  # the few points of a sliver
        projector = GeomAPI_ProjectPointOnSurf(gp_Pnt(*point), surface)
        worst = max(worst, float(projector.LowerDistance()) if projector.NbPoints() else float("inf"))
    if worst > tolerance_mm:
        raise StageError(f"a face has no triangulation, and filling it from its edges' nodes would leave it "
                         f"{worst:.3g} mm off its surface (more than {tolerance_mm:g} mm)")
    return loop[tris]


def mesh_deflection(shape) -> float:
    """Worst chordal deviation (mm) of a meshed B-rep's triangles from its surfaces.

    The largest ``Poly_Triangulation::Deflection`` over the faces: the distance
    BRepMesh measured between its facets and the exact surface while refining.
    """
    from OCP.BRep import BRep_Tool
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopLoc import TopLoc_Location


    worst = 0.0
    for face in subshapes(shape, TopAbs_FACE):
        tri = BRep_Tool.Triangulation_s(face, TopLoc_Location())
        if tri is not None:
            worst = max(worst, float(tri.Deflection()))
    return worst


def chordal_deviation(shape, vertices: np.ndarray, faces: np.ndarray, face_ids: np.ndarray) -> float:
    """Worst distance (mm) of a B-rep's tessellation from its surfaces, from the mesh itself.

    For planar, cylindrical and spherical faces (all of a lattice's and most
    of a holder's) the distance of every triangle's centroid and edge midpoints
    from the exact surface, vectorised over all triangles (each face's surface
    read once); for other surfaces BRepMesh's own estimate
    (:func:`mesh_deflection`'s, per face). BRepMesh's estimate alone
    overstates it on some trimmed spheres (0.2 mm for a 0.05 mm mesh whose
    centroids lie within 0.047 mm). ``face_ids`` (per triangle, -1 for none)
    index ``subshapes(shape, TopAbs_FACE)``, as :func:`brep_mesh` gives them.
    """
    from OCP.BRep import BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.GeomAbs import GeomAbs_Cylinder, GeomAbs_Plane, GeomAbs_Sphere
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopLoc import TopLoc_Location

    ids = np.asarray(face_ids, np.int64)
    used = np.zeros(int(ids.max(initial=-1)) + 1, bool)
    used[ids[ids >= 0]] = True
    # Per face: 0 plane, 1 cylinder, 2 sphere (its origin, unit direction, radius), 3 other.
    kind = np.full(len(used), 3, np.int8)
    origin, direction, radius = np.zeros((len(used), 3)), np.zeros((len(used), 3)), np.zeros(len(used))
    worst = 0.0
    for k, face in enumerate(subshapes(shape, TopAbs_FACE)):
        if k >= len(used):
            break
        if not used[k]:
            continue
        surface = BRepAdaptor_Surface(face)
        t = surface.GetType()
        if t == GeomAbs_Plane:
            pln = surface.Plane()
            kind[k], origin[k], direction[k] = 0, pln.Location().Coord(), pln.Axis().Direction().Coord()
        elif t == GeomAbs_Cylinder:
            cyl = surface.Cylinder()
            kind[k], origin[k], direction[k], radius[k] = (1, cyl.Location().Coord(), cyl.Axis().Direction().Coord(),
                                                           cyl.Radius())
        elif t == GeomAbs_Sphere:
            sph = surface.Sphere()
            kind[k], origin[k], radius[k] = 2, sph.Location().Coord(), sph.Radius()
        else:
            triangulation = BRep_Tool.Triangulation_s(face, TopLoc_Location())
            worst = max(worst, 0.0 if triangulation is None else float(triangulation.Deflection()))
    keep = np.flatnonzero((ids >= 0) & (ids < len(used)))
    f = ids[keep]
    keep, f = keep[kind[f] < 3], f[kind[f] < 3]
    tri = np.asarray(vertices, float)[np.asarray(faces, np.int64)[keep]]  # (m, 3, 3)
    samples = np.concatenate([tri.mean(axis=1)[:, None], 0.5 * (tri + np.roll(tri, -1, axis=1))], axis=1)
    q = samples - origin[f][:, None, :]  # (m, 4, 3): the centroid and edge midpoints from each surface's origin
    along = np.einsum("msk,mk->ms", q, direction[f])
    d = np.where((kind[f] == 0)[:, None], np.abs(along), 0.0)
    round_ = kind[f] > 0
    if round_.any():
        square = (q[round_] * q[round_]).sum(axis=2)
        r = np.where((kind[f][round_] == 1)[:, None], np.sqrt(np.maximum(square - along[round_] ** 2, 0.0)),
                     np.sqrt(square))
        d[round_] = np.abs(r - radius[f][round_][:, None])
    return max(worst, float(d.max(initial=0.0)))


#: How far (mm) a split pinched edge's new midpoint is pulled into its own sheet.
PINCH_SPLIT_MM = 1e-3


def unpinch(vertices: np.ndarray, faces: np.ndarray, face_ids: np.ndarray,
            max_rounds: int = 4) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Remove edges used by more than two triangles; returns (vertices, faces, flips, splits).

    Two sheets of a B-rep can meet along the same chord between two nodes (a
    lens between a sphere and a bar the mesher did not subdivide, or two
    B-rep edges between the same two vertices), so the closed mesh uses that
    edge four times and is no 2-manifold. For each such edge:

    - flip: when two of its triangles belong to one B-rep face, they are
      turned into the other diagonal of their quad (if that diagonal is new
      and the quad convex); the surface moves by no more than the quad's
      flatness;
    - split: otherwise the triangles are paired into the two sheets (each
      triangle using the edge one way with the most nearly coplanar one using
      it the other way) and one sheet's pair is split at a new vertex,
      :data:`PINCH_SPLIT_MM` off the edge's midpoint into that sheet, so the
      sheets no longer share the edge, also once an STL reader merges
      vertices by position.
    """
    vertices = np.asarray(vertices, float)
    faces = faces.copy()
    new_vertices: list[np.ndarray] = []
    flips = splits = 0

    def normals(tris: np.ndarray) -> np.ndarray:
        p = np.vstack([vertices, *new_vertices])[tris] if new_vertices else vertices[tris]
        return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])

    for _ in range(max_rounds):
        n = len(vertices) + len(new_vertices)
        und = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        key = und[:, 0] * n + und[:, 1]
        keys, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
        bad = np.flatnonzero(counts > 2)
        if not len(bad):
            break
        edge_of = inverse.reshape(-1, 3)  # slot k: edge from corner k to corner k+1
        added: set[int] = set()
        touched: set[int] = set()
        extra: list[np.ndarray] = []
        for e in bad:  # the few pinched edges, not the mesh
            tris, slots = np.nonzero(edge_of == e)
            if touched & set(tris.tolist()):
                continue  # a neighbour changed this round: look again next round
            done = False
            for fid in np.unique(face_ids[tris]):
                pick = np.flatnonzero(face_ids[tris] == fid)
                if len(pick) != 2:
                    continue
                (t1, t2), (k1, k2) = tris[pick], slots[pick]
                a, b, c = np.roll(faces[t1], -k1)
                b2, a2, d = np.roll(faces[t2], -k2)
                diagonal = int(min(c, d)) * n + int(max(c, d))
                i = int(np.searchsorted(keys, diagonal))
                if (a, b) != (a2, b2) or diagonal in added or (i < len(keys) and keys[i] == diagonal):
                    continue
                new = np.array([[c, a, d], [d, b, c]])
                if np.any(normals(new) @ normals(faces[[t1, t2]]).sum(axis=0) <= 0):
                    continue
                faces[[t1, t2]] = new
                added.add(diagonal)
                touched.update((int(t1), int(t2)))
                flips += 1
                done = True
                break
            if done:
                continue
            # Split: pair a triangle using the edge forwards with its most coplanar backwards one.
            rolled = np.array([np.roll(faces[t], -k) for t, k in zip(tris, slots)])
            a, b = rolled[0, 0], rolled[0, 1]
            forward = np.flatnonzero((rolled[:, 0] == a) & (rolled[:, 1] == b))
            backward = np.flatnonzero((rolled[:, 0] == b) & (rolled[:, 1] == a))
            if not len(forward) or not len(backward):
                continue
            nrm = normals(rolled)
            nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
            f, g = forward[0], backward[int(np.argmax(nrm[backward] @ nrm[forward[0]]))]
            c, d = rolled[f, 2], rolled[g, 2]
            allv = np.vstack([vertices, *new_vertices]) if new_vertices else vertices
            mid = 0.5 * (allv[a] + allv[b])
            inward = 0.5 * (allv[c] + allv[d]) - mid
            m = mid + PINCH_SPLIT_MM * inward / max(float(np.linalg.norm(inward)), 1e-300)
            new_vertices.append(m[None])
            mi = len(vertices) + len(new_vertices) - 1
            tf, tg = tris[f], tris[g]
            faces[tf] = [a, mi, c]
            faces[tg] = [b, mi, d]
            extra.append(np.array([[mi, b, c], [mi, a, d]]))
            touched.update((int(tf), int(tg)))
            splits += 1
        if extra:
            faces = np.vstack([faces, *extra])
            face_ids = np.concatenate([face_ids, np.full(2 * len(extra), -2)])
    if new_vertices:
        vertices = np.vstack([vertices, *new_vertices])
    return vertices, faces, flips, splits


def merge_by_position(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) with the vertices an STL file cannot tell apart (the same float32
    coordinates) made one, in first-seen order (deterministic)."""
    key = np.ascontiguousarray(np.asarray(vertices, np.float32)).view(np.dtype((np.void, 12))).ravel()
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return np.asarray(vertices, float)[first[order]], rank[inverse.ravel()][np.asarray(faces)]


def _padded(face_ids: np.ndarray, count: int) -> np.ndarray:
    """``face_ids`` cut or padded with -1 (no B-rep face) to ``count`` triangles."""
    return np.concatenate([face_ids, np.full(max(count - len(face_ids), 0), -1)])[:count]


def drop_collapsed(faces: np.ndarray, face_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(faces, face ids) without the triangles that have a repeated vertex.

    :func:`merge_by_position` collapses a sliver whose two corners share a
    float32 position. Such a triangle has no area in the file, and 3MF readers
    refuse it (lib3mf: "invalid parameter"). Its directed edges match one
    another (a-a; a-b and b-a), so dropping it keeps a closed mesh closed. It
    also takes two uses off the edge it doubled.
    """
    f = np.asarray(faces)
    keep = ~_repeated_vertex(f)
    return f[keep], np.asarray(face_ids)[keep]


def _repeated_vertex(faces: np.ndarray) -> np.ndarray:
    """(m,) True for the triangles that name one vertex twice or more."""
    return (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])


def closed_surface(faces: np.ndarray) -> tuple[bool, int]:
    """(closed, pinched edges) of a triangle mesh given by vertex ids.

    Closed means every directed edge is matched by as many reversed ones: no
    boundary and consistent winding, so the mesh bounds a volume. An edge used
    by four triangles (two surfaces meeting along a tiny B-rep edge of a lens
    the mesher did not subdivide) is allowed and counted as pinched.
    """
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).astype(np.int64)
    n = int(directed.max()) + 1 if len(directed) else 1
    # The directed edges and the reversed ones as the same multiset: equal once sorted.
    forward = np.sort(directed[:, 0] * n + directed[:, 1])
    closed = np.array_equal(forward, np.sort(directed[:, 1] * n + directed[:, 0]))
    undirected = np.sort(np.minimum(directed[:, 0], directed[:, 1]) * n + np.maximum(directed[:, 0], directed[:, 1]))
    # An edge used more than twice: the same key three places on in the sorted list.
    pinched = np.unique(undirected[2:][undirected[2:] == undirected[:-2]]) if len(undirected) > 2 else undirected[:0]
    return bool(closed), int(len(pinched))


def close_cracks(vertices: np.ndarray, faces: np.ndarray, max_width_mm: float,
                 max_edges: int = CRACK_MAX_EDGES) -> tuple[np.ndarray, int]:
    """Close thin boundary loops (cracks) of at most ``max_edges`` edges with a triangle fan.

    Booleans can leave two coincident B-rep edges where one shared edge was
    due (a T-junction: one side split into more nodes than the other); the
    mesh then has a sliver crack where the two edges' polylines differ, at
    most about the chordal deflection wide. A loop counts as a crack when the
    fan closing it has less area than a strip ``max_width_mm`` wide along its
    perimeter (:func:`export_stl` passes its deflection); real openings are
    left for :func:`closed_surface` to reject. Returns the faces and the
    number of cracks closed.
    """
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    n = int(faces.max()) + 1
    key = directed[:, 0] * n + directed[:, 1]
    open_edges = directed[~np.isin(key, directed[:, 1] * n + directed[:, 0])]
    try:
        loops = edge_loops(open_edges)
    except ValueError:  # a vertex starts two open edges: not simple cracks
        return faces, 0
    new = []
    for loop in loops:  # the few open loops, not the mesh
        if not 3 <= len(loop) <= max_edges:
            continue
        i = np.arange(1, len(loop) - 1)
        fan = np.stack([np.full(len(i), loop[0]), loop[i + 1], loop[i]], axis=1)
        p = vertices[fan]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
        ring = vertices[loop]
        perimeter = np.linalg.norm(ring - np.roll(ring, -1, axis=0), axis=1).sum()
        if area <= max_width_mm * perimeter:
            new.append(fan.astype(faces.dtype))
    return (np.vstack([faces, *new]) if new else faces), len(new)


@dataclass(frozen=True, eq=False)
class PartMesh:
    """A B-rep's triangle mesh, checked: closed and 2-manifold (every edge used by exactly two triangles).

    vertices (n, 3) mm, faces (m, 3) vertex ids; deflection_mm: the absolute
    chordal deflection asked for (finer when refined); chordal_deviation_mm:
    the worst deviation of the mesh from the B-rep (:func:`chordal_deviation`);
    cracks_closed, pinches_flipped and pinches_split: repairs made
    (:func:`close_cracks`, :func:`unpinch`); refinements: times the deflection was halved to get rid
    of pinched edges no flip could remove; faces_filled: sliver faces BRepMesh left bare, filled
    from their edges' nodes (:func:`brep_mesh`); collapsed_dropped: triangles left with a repeated
    vertex once vertices at one float32 position were merged, dropped (:func:`drop_collapsed`).
    """

    vertices: np.ndarray
    faces: np.ndarray
    deflection_mm: float
    chordal_deviation_mm: float
    cracks_closed: int = 0
    pinches_flipped: int = 0
    pinches_split: int = 0
    refinements: int = 0
    faces_filled: int = 0
    collapsed_dropped: int = 0

    def facts(self) -> dict:
        return {"triangles": int(len(self.faces)), "vertices": int(len(self.vertices)),
                "deflection_mm": self.deflection_mm,
                "chordal_deviation_mm": round(self.chordal_deviation_mm, 5),
                "closed_2_manifold": True, "cracks_closed": self.cracks_closed,
                "pinched_edges_flipped": self.pinches_flipped, "pinched_edges_split": self.pinches_split,
                "refinements": self.refinements, "faces_filled": self.faces_filled,
                "collapsed_triangles_dropped": self.collapsed_dropped}

    def moved(self, offset_mm) -> PartMesh | None:
        """This mesh translated by ``offset_mm`` (3,) mm, as an STL file there holds it: vertices at one
        float32 position made one (:func:`merge_by_position`) and the triangles that leaves with a repeated
        vertex dropped (counted in ``collapsed_dropped``). None when that leaves no closed 2-manifold
        (float32 is coarse far from the origin): then the moved B-rep has to be meshed again."""
        vertices, faces = merge_by_position(self.vertices + np.asarray(offset_mm, float), self.faces)
        kept = faces[~_repeated_vertex(faces)]
        closed, pinched = closed_surface(kept)
        if not closed or pinched:
            return None
        return replace(self, vertices=vertices, faces=kept,
                       collapsed_dropped=self.collapsed_dropped + len(faces) - len(kept))


#: How often :func:`part_mesh` halves the deflection to get rid of open cracks, pinched edges or
#: faces meshed coarser than asked.
MAX_REFINEMENTS = 2
#: A measured chordal deviation above this x the asked deflection is meshed again finer.
DEVIATION_SLACK = 1.5


def part_mesh(shape, deflection_mm: float = STL_DEFLECTION_MM, angular_deflection_deg: float = 30.0,
              name: str = "part", brep_volume_mm3: float | None = None, parallel: bool = True) -> PartMesh:
    """Tessellate a B-rep into a closed 2-manifold :class:`PartMesh` (absolute deflection, mm).

    Sliver faces BRepMesh leaves bare are filled from their edges' nodes
    (:func:`_mesh_absolute`, :func:`brep_mesh`). The triangles of all faces are stitched through the B-rep's own edges
    (:func:`brep_mesh`), not by merging vertices by position, so the check
    sees the shell OCCT built; cracks narrower than the deflection at boolean
    T-junctions are fanned shut (:func:`close_cracks`), edges two sheets share
    are flipped away (:func:`unpinch`), and where that is not enough (a crack
    left open, an edge still pinched, or a face whose measured deviation
    exceeds ``DEVIATION_SLACK`` x the deflection) the shape is meshed again at
    half the deflection (up to :data:`MAX_REFINEMENTS` times).

    Args:
        shape: build123d Shape (a Part from :func:`splintcad.brep.solid.build_solid`).
        deflection_mm: absolute chordal deflection (largest distance between a
            triangle and the true surface), mm.
        angular_deflection_deg: largest angle between neighbouring triangles'
            normals. The 30 degree default leaves ``deflection_mm`` in control
            for 2 mm bars (0.05 mm needs about 14 segments per circle, 26
            degrees); 15 degrees would override it.
        name: what to call the shape in errors.
        brep_volume_mm3: the shape's volume when already known (integrating
            it again costs seconds on a splint part).
        parallel: mesh the faces in OCCT's threads (the same mesh); False in
            a forked worker process, whose parent's thread pool it cannot use.

    Raises :class:`StageError` when the mesh is not closed or keeps a pinched
    edge, or its volume differs from the B-rep's by more than the deflection
    allows (1.1 x deflection x area + 0.1 %).
    """
    from OCP.BRepTools import BRepTools

    deflection = float(deflection_mm)
    for refinement in range(MAX_REFINEMENTS + 1):
        if refinement:
            BRepTools.Clean_s(shape.wrapped)
            deflection *= 0.5
        filled = _mesh_absolute(shape, deflection, angular_deflection_deg, parallel)
        vertices, faces, face_ids = brep_mesh(shape.wrapped, return_face_ids=True, fill_tolerance_mm=deflection)
        deviation = chordal_deviation(shape.wrapped, vertices, faces, face_ids)
        if deviation > DEVIATION_SLACK * float(deflection_mm) and refinement < MAX_REFINEMENTS:
            continue  # BRepMesh left a face coarser than asked (seen on a small trimmed sphere): finer
        closed, _pinched = closed_surface(faces)
        cracks = 0
        if not closed:
            faces, cracks = close_cracks(vertices, faces, deflection)
            face_ids = _padded(face_ids, len(faces))
            closed, _pinched = closed_surface(faces)
        if not closed and refinement < MAX_REFINEMENTS:
            continue  # a crack at a sliver face of the split: a finer mesh gives its edges shared nodes
        if not closed:
            raise StageError(f"{name}: tessellation is not watertight even at {deflection:g} mm deflection")
        vertices, faces, flips, splits = unpinch(vertices, faces, face_ids)
        # As an STL reader sees it: vertices at the same (float32) position are one. Two sheets of the
        # B-rep that meet at distinct vertices of the same place share an edge then: split it too.
        vertices, faces = merge_by_position(vertices, faces)
        merged = len(faces)
        faces, ids = drop_collapsed(faces, _padded(face_ids, len(faces)))
        collapsed = merged - len(faces)
        closed, pinched = closed_surface(faces)
        if closed and pinched:
            vertices, faces, more_flips, more_splits = unpinch(vertices, faces, ids)
            flips, splits = flips + more_flips, splits + more_splits
            vertices, faces = merge_by_position(vertices, faces)
            merged = len(faces)
            faces, _ = drop_collapsed(faces, _padded(ids, len(faces)))
            collapsed += merged - len(faces)
            closed, pinched = closed_surface(faces)
        if closed and pinched == 0:
            break
    else:
        raise StageError(f"{name}: {pinched} edges of the tessellation are used by more than two triangles "
                         f"even at {deflection:g} mm deflection")
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    # Facets lie within the deflection of the surface, so the volumes may
    # differ by at most about deflection x area; more means lost pieces.
    brep_volume = shape.volume if brep_volume_mm3 is None else float(brep_volume_mm3)
    allowed = 1.1 * deflection * mesh.area + 1e-3 * brep_volume
    if abs(mesh.volume - brep_volume) > allowed:
        raise StageError(f"{name}: mesh volume {mesh.volume:.1f} mm3 vs B-rep {brep_volume:.1f} mm3")
    return PartMesh(vertices, faces, deflection, deviation, cracks, flips, splits, refinement, filled, collapsed)


_TO_MESH: dict[int, dict[str, tuple[object, dict]]] = {}
"""Per :class:`PartMeshJobs`, ``{name: (shape, part_mesh keywords)}``: forked workers inherit it, so
the shapes are not sent to them."""


def _mesh_in_worker(token: int, name: str) -> PartMesh:
    shape, kwargs = _TO_MESH[token][name]
    return part_mesh(shape, **kwargs, parallel=False)  # OCCT's thread pool is the parent's


class PartMeshJobs:
    """:func:`part_mesh` of several shapes side by side in forked worker processes (as many as shapes,
    at most ``workers``) while the caller goes on; :meth:`result` waits for them.

    The workers inherit the shapes (nothing is serialised but the meshes coming
    back) and mesh them serially, each as :func:`part_mesh` does in this
    process, so the meshes are the same. With ``workers`` 1 (default
    :func:`splintcad.brep.workers.default_workers`), one shape, or no workers
    to be had (no fork, a daemon process), :meth:`result` meshes them here
    instead, as it meshes those of a worker that died. ``shapes``: ``{name:
    build123d Shape}``; ``volumes``: ``{name: B-rep volume mm^3}`` where known;
    ``labels``: ``{name: what errors call it}``. :meth:`completed` hands them
    out as they are done, so the caller can go on with the first while the
    others are meshed.
    """

    def __init__(self, shapes: Mapping[str, object], deflection_mm: float = STL_DEFLECTION_MM,
                 angular_deflection_deg: float = 30.0, volumes: Mapping[str, float] | None = None,
                 labels: Mapping[str, str] | None = None, workers: int | None = None):
        self._jobs = {name: (shape, {"deflection_mm": deflection_mm, "angular_deflection_deg": angular_deflection_deg,
                                     "name": (labels or {}).get(name, name),
                                     "brep_volume_mm3": (volumes or {}).get(name)})
                      for name, shape in shapes.items()}
        workers = min(default_workers() if workers is None else int(workers), len(self._jobs))
        self._pool = self._futures = None
        self._done: dict[str, PartMesh] = {}
        if workers > 1 and "fork" in multiprocessing.get_all_start_methods():  # spawned ones would not inherit
            self._token = id(self)
            _TO_MESH[self._token] = self._jobs  # before the first submit: the workers fork then
            self._pool = fork_pool(workers)
            try:
                self._futures = {name: self._pool.submit(_mesh_in_worker, self._token, name) for name in self._jobs}
            except Exception:  # no workers here (a daemon process may not start any): mesh in result()
                self._futures = None
                self.close()

    def close(self) -> None:
        """End the workers (also when their meshes are not wanted any more)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
            _TO_MESH.pop(self._token, None)

    def __len__(self) -> int:
        """How many shapes are meshed."""
        return len(self._jobs)

    def running(self) -> int:
        """How many meshes are still being made in workers (0 without workers)."""
        return sum(not f.done() for f in self._futures.values()) if self._futures is not None and self._pool else 0

    def completed(self) -> Iterator[tuple[str, PartMesh]]:
        """``(name, PartMesh)`` of every shape as its mesh is done (in the order they finish; with no
        workers, in the order of ``shapes``, meshed here); :meth:`result` then has them all."""
        if self._futures is not None:
            names = {future: name for name, future in self._futures.items() if name not in self._done}
            try:
                for future in as_completed(names):
                    self._done[names[future]] = future.result()
                    yield names[future], self._done[names[future]]
            except BrokenProcessPool:
                pass  # a worker died (out of memory, say): what is missing is meshed here
        for name, (shape, kwargs) in self._jobs.items():
            if name not in self._done:
                self._done[name] = part_mesh(shape, **kwargs)
                yield name, self._done[name]

    def result(self) -> dict[str, PartMesh]:
        """``{name: PartMesh}`` in the order of ``shapes``; raises what :func:`part_mesh` raised."""
        try:
            for _ in self.completed():
                pass
        finally:
            self.close()
        return {name: self._done[name] for name in self._jobs}


def write_stl(mesh: PartMesh, path: str | os.PathLike) -> Path:
    """Write a checked :class:`PartMesh` as binary STL, atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(tmp, file_type="stl")
    return path


def export_stl(shape, path: str | os.PathLike, deflection_mm: float = STL_DEFLECTION_MM,
               angular_deflection_deg: float = 30.0) -> Path:
    """Write a binary STL tessellated from the B-rep (:func:`part_mesh`); checked before the rename.

    Raises :class:`StageError` (and writes nothing) when the mesh is not a
    closed 2-manifold or loses volume (see :func:`part_mesh`).
    """
    path = Path(path)
    return write_stl(part_mesh(shape, deflection_mm, angular_deflection_deg, name=str(path)), path)


def write_3mf(meshes: Mapping[str, tuple[np.ndarray, np.ndarray]], path: str | os.PathLike,
              colours: Mapping[str, tuple[float, float, float]] | None = None) -> Path:
    """Write a 3MF (mm) through lib3mf: one named, coloured mesh object per entry, each a build item.

    ``meshes``: ``{name: (vertices (n, 3) mm, triangles (m, 3))}``, e.g. from
    :func:`part_mesh`. Colours (default :data:`PART_COLOURS`) are a base
    material per part, set as the object's property. The UUIDs lib3mf would draw
    at random are derived from the names and the mesh content, so the same
    meshes give the same file. An empty mesh is refused (``ValueError``).
    """
    import lib3mf

    colours = {**PART_COLOURS, **(colours or {})}
    wrapper = lib3mf.get_wrapper()
    model = wrapper.CreateModel()
    model.SetUnit(lib3mf.ModelUnit.MilliMeter)
    materials = model.AddBaseMaterialGroup()
    digest = hashlib.sha256()
    for name, (vertices, triangles) in meshes.items():
        if len(vertices) < 3 or len(triangles) < 1:
            raise ValueError(f"3MF object {name!r} has no triangles")
        v = np.ascontiguousarray(vertices, dtype=np.float32)
        t = np.ascontiguousarray(triangles, dtype=np.uint32)
        digest.update(name.encode() + v.tobytes() + t.tobytes())
        content = uuid.UUID(bytes=digest.copy().digest()[:16])
        mesh = model.AddMeshObject()
        mesh.SetName(name)
        # ctypes arrays over the numpy buffers, handed to the C call itself: the binding's
        # SetGeometry copies them element by element (0.3 s a part).
        mesh._wrapper.checkError(mesh, mesh._wrapper.lib.lib3mf_meshobject_setgeometry(
            mesh._handle, ctypes.c_uint64(len(v)), (lib3mf.Position * len(v)).from_buffer(v),
            ctypes.c_uint64(len(t)), (lib3mf.Triangle * len(t)).from_buffer(t)))
        r, g, b = colours.get(name, _DEFAULT_COLOUR)
        index = materials.AddMaterial(name, wrapper.RGBAToColor(*(int(round(255 * c)) for c in (r, g, b)), 255))
        mesh.SetObjectLevelProperty(materials.GetResourceID(), index)
        mesh.SetUUID(str(uuid.uuid5(content, "object")))
        item = model.AddBuildItem(mesh, wrapper.GetIdentityTransform())
        item.SetUUID(str(uuid.uuid5(content, "item")))
    model.SetBuildUUID(str(uuid.uuid5(uuid.UUID(bytes=digest.digest()[:16]), "build")))
    path = Path(path)
    with atomic_path(path) as tmp:
        model.QueryWriter("3mf").WriteToFile(str(tmp))
        _fix_zip_dates(tmp)
    return path


def export_3mf(shape_or_parts, path: str | os.PathLike, deflection_mm: float = STL_DEFLECTION_MM,
               angular_deflection_deg: float = 30.0) -> Path:
    """Write 3MF (mm): one named, coloured object per labelled part, meshed as :func:`export_stl` meshes.

    ``shape_or_parts`` as for :func:`export_step`. Every object is the closed
    2-manifold :func:`part_mesh` makes (absolute ``deflection_mm``).
    """
    from build123d import Compound, Solid
    from OCP.TopAbs import TopAbs_SOLID

    meshes = {}
    for name, shape in _named_solids(shape_or_parts, "splint"):
        wrapped = Solid(shape) if shape.ShapeType() == TopAbs_SOLID else Compound(shape)
        m = part_mesh(wrapped, deflection_mm, angular_deflection_deg, name=name)
        meshes[name] = (m.vertices, m.faces)
    return write_3mf(meshes, path)


#: The date every 3MF zip entry gets (2021-03-01 00:00 as MS-DOS date and time fields).
_ZIP_DATE, _ZIP_TIME = ((2021 - 1980) << 9) | (3 << 5) | 1, 0


def _fix_zip_dates(path: Path) -> None:
    """Rewrite the zip with fixed entry dates and plain (not ZIP64) headers, so the same model gives
    the same bytes: each entry's compressed data is copied as it is (lib3mf's deflate), the headers
    are written anew (:func:`zip_with_fixed_dates`)."""
    data = path.read_bytes()
    path.write_bytes(zip_with_fixed_dates(data))


def zip_with_fixed_dates(data: bytes) -> bytes:
    """The zip ``data`` with new local headers and central directory: fixed dates, no extra fields,
    made by Unix, the entries' compressed bytes, CRCs, sizes, names and external attributes kept.
    An archive this cannot copy (encrypted or 4 GB entries, not deflated or stored) is recompressed
    by :mod:`zipfile` instead."""
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        infos = archive.infolist()
        if any(i.flag_bits & 1 or i.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED)
               or max(i.compress_size, i.file_size, i.header_offset) >= 0xFFFFFFFF for i in infos):
            return _zip_recompressed(archive)
    out, central = bytearray(), bytearray()
    for info in infos:
        name = info.filename.encode("utf-8")
        at = info.header_offset
        if data[at:at + 4] != b"PK\x03\x04":
            raise StageError("3MF: lib3mf wrote a zip entry without its local header")
        skip = 30 + sum(struct.unpack_from("<HH", data, at + 26))
        raw = data[at + skip:at + skip + info.compress_size]
        flags = 0x800 if info.flag_bits & 0x800 else 0  # UTF-8 names
        fixed = (20, flags, info.compress_type, _ZIP_TIME, _ZIP_DATE, info.CRC, info.compress_size, info.file_size,
                 len(name))
        central += struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, (3 << 8) | 20, *fixed, 0, 0, 0, 0,
                               info.external_attr, len(out)) + name
        out += struct.pack("<IHHHHHIIIHH", 0x04034B50, *fixed, 0) + name + raw
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(infos), len(infos), len(central), len(out), 0)
    return bytes(out + central + end)


def _zip_recompressed(archive: zipfile.ZipFile) -> bytes:
    """The entries of ``archive`` written anew by :mod:`zipfile`, fixed dates, deflate level 1."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as new:
        for info in archive.infolist():
            entry = zipfile.ZipInfo(info.filename, date_time=(2021, 3, 1, 0, 0, 0))
            entry.compress_type, entry.external_attr = zipfile.ZIP_DEFLATED, info.external_attr
            new.writestr(entry, archive.read(info), compresslevel=1)
    return buf.getvalue()
