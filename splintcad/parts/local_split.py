"""The split done where it changes something: one general fuse of the faces near the holders and the gap.

The lattice solid (:func:`splintcad.brep.solid.build_solid`) has thousands of
faces, and a boolean of the whole solid with the holders and the split planes
processes every one of them. But a face far from every holder and from the
split gap ends up unchanged in ``top`` or ``bottom``. So only the *local* faces
(bounding box within ``BOX_TOLERANCE_MM`` of a holder, of a re-cut hole, or of the
gap slab) go into one OCCT general fuse (``BOPAlgo_Builder``) with the holders,
their cutters and the two planes at +/- gap/2; it only splits faces where they
cross. Every split face is then kept or dropped by one point inside it, the
same way as a cluster's hub faces (:mod:`splintcad.brep.hub_cluster`):

- a lattice face piece stays where it is outside every holder and cutter;
- a holder face piece where it is outside the lattice (bars and node spheres
  tested in closed form), or on a hole wall (shared with its cutter);
- a cutter face piece, turned inside out, where it lies inside the lattice
  (a bar running through a hole);
- a plane piece (a cap) where it lies inside the lattice or a holder and
  outside every cutter: the planar end face of a part;
- and any piece inside the gap slab goes to the gap (removed material).

The far faces and the kept pieces share their edges (the general fuse keeps an
edge it does not split), so each side's faces close into shells without
sewing; every edge must bound exactly two faces of a side. Each shell becomes
a solid; per side the largest is the part and the others are crumbs.

Checks (a failure raises :class:`LocalSplitError`, a ``StageError``, and the caller
falls back to the whole-solid booleans of :mod:`splintcad.parts.split`): a
classification point within ``CLASSIFY_TOLERANCE_MM`` of another solid's
boundary; an edge of a side bounding other than two faces; a part whose faces
bound no positive volume; a new face that ``BRepCheck`` finds invalid. The volumes come
from the same faces: the unsplit volume (lattice, holders, re-cut holes, no gap)
and the gap are sums over the split pieces, the parts' volumes over their
faces (the far ones integrated to 1e-3 each, which puts a part's volume within
about 1e-5 of an exact integration: a weight to the milligram), so the
balance unsplit = top + bottom + gap + crumbs checks that the pieces of every
local face add up to that face.

All lengths mm, volumes mm^3.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from OCP.BOPAlgo import BOPAlgo_Builder
from OCP.BOPTools import BOPTools_AlgoTools3D
from OCP.Bnd import Bnd_Box
from OCP.BRep import BRep_Builder, BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Curve
from OCP.BRepBndLib import BRepBndLib
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeSolid
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepClass3d import BRepClass3d_SolidClassifier
from OCP.BRepGProp import BRepGProp_Domain, BRepGProp_Face, BRepGProp_Vinert
from OCP.gp import gp_Dir, gp_Pln, gp_Pnt, gp_Pnt2d
from OCP.IntTools import IntTools_Context
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_IN, TopAbs_ON, TopAbs_OUT
from OCP.TopExp import TopExp
from OCP.TopoDS import TopoDS, TopoDS_Shape, TopoDS_Shell
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape, TopTools_IndexedMapOfShape, TopTools_ListOfShape
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..brep.bars import BarSet, bar_trims
from ..brep.occ import compound, subshapes
from ..errors import StageError

#: Faces whose bounding box comes this close (mm) to a holder, a cutter or the gap slab are local.
BOX_TOLERANCE_MM = 0.05
#: A classification point this close (mm) to another solid's boundary cannot be classified.
CLASSIFY_TOLERANCE_MM = 1e-6
#: Relative error bound of the volume integrals of the local faces and their pieces (adaptive).
PIECE_REL_ERROR = 1e-4
#: The same for the lattice's faces when the B-rep builder did not measure them (most of the faces).
FAR_REL_ERROR = 1e-3


class LocalSplitError(StageError):
    """A check of the local split failed; ``holders`` are the holders (indices) whose faces are
    involved, when known: moving them a little usually clears a tangency."""

    def __init__(self, problem: str, holders: Sequence[int] = ()):
        super().__init__(problem)
        self.holders = tuple(sorted(set(holders)))


@dataclass(frozen=True, eq=False)
class LocalSplit:
    """The two parts of a split made by one local general fuse (mm, mm^3).

    top, bottom: one solid each (OCCT shapes).
    volumes: ``{"top": ..., "bottom": ...}``, from their faces.
    unsplit_volume_mm3: lattice united with the holders, holes re-cut, no gap.
    gap_volume_mm3: material removed by the gap slab.
    dropped: per part, the volumes of the loose fragments dropped.
    local_faces: lattice faces that went into the fuse (of ``lattice_faces``).
    unfused: the holders (indices) no part of which lies inside the lattice: not fused to it.
    near_faces: per part, its faces made by the fuse (all its faces within reach of the gap).
    seconds: wall time per step.
    """

    top: TopoDS_Shape
    bottom: TopoDS_Shape
    volumes: dict[str, float]
    unsplit_volume_mm3: float
    gap_volume_mm3: float
    dropped: dict[str, list[float]]
    local_faces: int
    lattice_faces: int
    unfused: tuple[int, ...] = ()
    near_faces: dict[str, list] = field(default_factory=dict, repr=False)
    seconds: dict[str, float] = field(default_factory=dict)


# --------------------------------------------------------------------------- small OCCT helpers


def face_boxes(faces: Sequence[TopoDS_Shape]) -> np.ndarray:
    """(n, 6) axis-aligned boxes (min xyz, max xyz) of shapes, mm (OCCT's, tolerances included)."""
    out = np.empty((len(faces), 6))
    for i, f in enumerate(faces):
        box = Bnd_Box()
        BRepBndLib.Add_s(f, box, False)
        out[i, :3] = box.CornerMin().Coord()
        out[i, 3:] = box.CornerMax().Coord()
    return out


def _images(op: BOPAlgo_Builder, shape: TopoDS_Shape) -> list:
    """What the general fuse made of a face: its split parts (oriented as it), or itself."""
    rest, parts = TopTools_ListOfShape(), []
    rest.Assign(op.Modified(shape))
    while rest.Extent():  # emptied from the front: iterating an OCP list raises at its end (slow)
        parts.append(TopoDS.Face_s(rest.First()))
        rest.RemoveFirst()
    return parts if parts else [shape]


def _inner_points(faces: Sequence[TopoDS_Shape], context: IntTools_Context) -> np.ndarray:
    """(n, 3) one point inside each face, mm."""
    pts = np.empty((len(faces), 3))
    for k, face in enumerate(faces):
        p, uv = gp_Pnt(), gp_Pnt2d()
        if BOPTools_AlgoTools3D.PointInFace_s(face, p, uv, context) != 0:
            raise LocalSplitError("local split: no point found inside a split face")
        pts[k] = p.Coord()
    return pts


def _face_volumes(faces: Sequence[TopoDS_Shape], rel_error: float | None) -> np.ndarray:
    """(n,) what each face adds to the volume of a solid it bounds (its cone to the origin), mm^3;
    adaptive to ``rel_error``, or OCCT's fixed Gauss rule for None."""
    origin = gp_Pnt(0.0, 0.0, 0.0)
    out = np.empty(len(faces))
    for k, f in enumerate(faces):
        if rel_error is None:
            out[k] = BRepGProp_Vinert(BRepGProp_Face(f, True), BRepGProp_Domain(f), origin).Mass()
        else:
            out[k] = BRepGProp_Vinert(BRepGProp_Face(f, True), BRepGProp_Domain(f), origin, rel_error).Mass()
    return out


def _reversed(face: TopoDS_Shape) -> TopoDS_Shape:
    return TopoDS.Face_s(face.Reversed())


# --------------------------------------------------------------------------- inside tests


def lattice_depth(bars: BarSet, points: np.ndarray) -> np.ndarray:
    """(n,) how deep points lie inside the union of the bars and node spheres (mm, negative outside):
    the largest over the primitives of the least distance to their bounding surfaces. Bars are
    cylinders between their trims (inside the node spheres), as the B-rep builds them."""
    p = np.asarray(points, float).reshape(-1, 3)
    if not len(p):
        return np.zeros(0)
    lo, hi = p.min(axis=0), p.max(axis=0)
    reach = float(max(bars.node_radius.max(), bars.bar_radius.max())) + 1.0
    a, b = bars.nodes[bars.edges[:, 0]], bars.nodes[bars.edges[:, 1]]
    near = np.all((np.maximum(a, b) >= lo - reach) & (np.minimum(a, b) <= hi + reach), axis=1)
    depth = np.full(len(p), -np.inf)
    if near.any():
        ks = np.nonzero(near)[0]
        t0, t1 = bar_trims(bars, ks)
        d = b[ks] - a[ks]
        length = np.linalg.norm(d, axis=1)
        d = d / length[:, None]
        q = p[:, None, :] - a[ks][None]  # (n, m, 3)
        axial = np.einsum("nmk,mk->nm", q, d)
        radial = np.sqrt(np.maximum(np.einsum("nmk,nmk->nm", q, q) - axial ** 2, 0.0))
        piece = np.minimum(np.minimum(bars.bar_radius[ks][None] - radial, axial - t0[None]),
                           (length - t1)[None] - axial)
        depth = np.maximum(depth, piece.max(axis=1))
    close = np.all((bars.nodes >= lo - reach) & (bars.nodes <= hi + reach), axis=1)
    if close.any():
        vs = np.nonzero(close)[0]
        sphere = bars.node_radius[vs][None] - np.linalg.norm(p[:, None, :] - bars.nodes[vs][None], axis=2)
        depth = np.maximum(depth, sphere.max(axis=1))
    return depth


class _Solid:
    """A small solid (a holder, a cutter) and its box, for point-in-solid tests."""

    def __init__(self, shape: TopoDS_Shape):
        self.shape = shape
        self.box = face_boxes([shape])[0]
        self.classifier = BRepClass3d_SolidClassifier(shape)

    def state(self, points: np.ndarray) -> np.ndarray:
        """(n,) where each point lies: ``OUT`` (0), ``IN`` (1) or ``ON`` the boundary (2)."""
        out = np.zeros(len(points), np.int8)
        lo, hi = self.box[:3] - BOX_TOLERANCE_MM, self.box[3:] + BOX_TOLERANCE_MM
        for k in np.nonzero(np.all((points >= lo) & (points <= hi), axis=1))[0].tolist():
            self.classifier.Perform(gp_Pnt(*points[k].tolist()), CLASSIFY_TOLERANCE_MM)
            state = self.classifier.State()
            out[k] = IN if state == TopAbs_IN else ON if state == TopAbs_ON else OUT
        return out


OUT, IN, ON = 0, 1, 2


# --------------------------------------------------------------------------- the split


def _components(faces: list, holder_boxes: np.ndarray | None = None) -> list[list]:
    """The faces grouped into closed pieces (connected by shared edges). Raises LocalSplitError
    unless every edge bounds exactly two of them (a pole's degenerate edge one), naming the
    holders whose ``holder_boxes`` ((h, 6), grown by 1 mm) hold such an edge."""
    comp = compound(faces)
    uses, index = TopTools_IndexedDataMapOfShapeListOfShape(), TopTools_IndexedMapOfShape()
    TopExp.MapShapesAndAncestors_s(comp, TopAbs_EDGE, TopAbs_FACE, uses)
    for f in faces:
        index.Add(f)
    rows, cols, bad = [], [], []
    for i in range(1, uses.Extent() + 1):
        around = uses.FindFromIndex(i)
        edge = TopoDS.Edge_s(uses.FindKey(i))
        if around.Extent() == 1 and BRep_Tool.Degenerated_s(edge):
            continue
        if around.Extent() != 2:
            curve = BRepAdaptor_Curve(edge)
            bad.append((around.Extent(), curve.Value(0.5 * (curve.FirstParameter() + curve.LastParameter())).Coord()))
            continue
        rows.append(index.FindIndex(around.First()) - 1)
        cols.append(index.FindIndex(around.Last()) - 1)
    if bad:
        at = np.array([p for _, p in bad])
        near = _holders_at(holder_boxes, at)
        raise LocalSplitError(f"local split: {len(bad)} edges of a part bound other than two faces "
                              f"(the first {bad[0][0]}, at {np.round(at[0], 2).tolist()})", near)
    n = index.Extent()
    if n != len(faces):
        raise LocalSplitError("local split: a face appears twice in a part")
    _, label = connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)), directed=False)
    groups: dict[int, list] = {}
    for f, g in zip(faces, label.tolist()):
        groups.setdefault(g, []).append(f)
    return [groups[g] for g in sorted(groups)]


def _holders_at(holder_boxes: np.ndarray | None, points: np.ndarray) -> list[int]:
    """The holders whose boxes (grown by 1 mm) hold any of the points."""
    if holder_boxes is None:
        return []
    return [k for k, box in enumerate(holder_boxes)
            if np.all((points >= box[:3] - 1.0) & (points <= box[3:] + 1.0), axis=1).any()]


def _solid(faces: list) -> TopoDS_Shape:
    """The solid bounded by closed faces (every edge bounds two: :func:`_components`) oriented
    outwards: the caller has checked that the volume they bound is positive. (``BRepLib.
    OrientClosedSolid`` would classify a point against the whole part, a tenth of a second.)"""
    builder, shell = BRep_Builder(), TopoDS_Shell()
    builder.MakeShell(shell)
    for f in faces:
        builder.Add(shell, f)
    shell.Closed(True)
    return BRepBuilderAPI_MakeSolid(shell).Solid()


def split_local(lattice: TopoDS_Shape, bars: BarSet, holders: Sequence[TopoDS_Shape],
                cutters: Sequence[TopoDS_Shape | None], plane, gap_mm: float,
                max_fragment_fraction: float = 0.01, face_volumes: np.ndarray | None = None) -> LocalSplit:
    """``lattice`` (a solid of ``bars``) united with ``holders``, each holder's cutter (or None) cut out
    again, and split into top (+normal side of ``plane``) and bottom with a slab ``gap_mm`` thick removed.

    Each side keeps its largest solid; smaller ones (crumbs, below ``max_fragment_fraction`` of it)
    are dropped and reported. ``face_volumes`` (mm^3, optional): what each face of ``lattice`` (in
    ``subshapes(lattice, TopAbs_FACE)`` order) adds to its volume, as the B-rep builder measured it.
    Raises :class:`LocalSplitError` (a :class:`StageError`) when a check fails (see the module).
    """
    if gap_mm <= 0:
        raise LocalSplitError("local split: needs a gap > 0 (two planes)")
    times: dict[str, float] = {}
    t = time.perf_counter()
    n, p0, half = np.asarray(plane.normal, float), np.asarray(plane.point, float), 0.5 * gap_mm
    faces = subshapes(lattice, TopAbs_FACE)
    fb = face_boxes(faces)
    centre, extent = 0.5 * (fb[:, :3] + fb[:, 3:]), 0.5 * (fb[:, 3:] - fb[:, :3])
    hc, hr = (centre - p0) @ n, extent @ np.abs(n)
    local = (hc - hr < half + BOX_TOLERANCE_MM) & (hc + hr > -half - BOX_TOLERANCE_MM)
    holder_solids = [_Solid(h) for h in holders]
    holder_boxes = np.array([s.box for s in holder_solids]).reshape(-1, 6)
    cutter_solids = [None if c is None else _Solid(c) for c in cutters]
    for s in holder_solids + [c for c in cutter_solids if c is not None]:
        lo, hi = s.box[:3] - BOX_TOLERANCE_MM, s.box[3:] + BOX_TOLERANCE_MM
        local |= np.all((fb[:, :3] <= hi) & (fb[:, 3:] >= lo), axis=1)
    local_idx = np.nonzero(local)[0]
    local_faces = [faces[i] for i in local_idx.tolist()]
    far = ~local
    far_top = far & (hc > 0)
    far_bottom = far & (hc < 0)
    size = float(np.abs(fb[local] - np.r_[p0, p0]).max()) + 10.0 if local.any() else 10.0
    planes = []
    for off in (half, -half):
        q = p0 + off * n
        planes.append(BRepBuilderAPI_MakeFace(gp_Pln(gp_Pnt(*q.tolist()), gp_Dir(*n.tolist())),
                                              -size, size, -size, size).Face())

    # Of a holder's faces only those near a local lattice face or the slab can be split.
    lb = fb[local]

    def near(shape, whole: bool) -> tuple[list, list[bool]]:
        sf = subshapes(shape, TopAbs_FACE)
        if whole:
            return sf, [True] * len(sf)
        boxes = face_boxes(sf)
        c, e = 0.5 * (boxes[:, :3] + boxes[:, 3:]), 0.5 * (boxes[:, 3:] - boxes[:, :3])
        sc, sr = (c - p0) @ n, e @ np.abs(n)
        slab = (sc - sr < half + BOX_TOLERANCE_MM) & (sc + sr > -half - BOX_TOLERANCE_MM)
        touch = np.all((boxes[:, None, :3] <= lb[None, :, 3:] + BOX_TOLERANCE_MM)
                       & (boxes[:, None, 3:] >= lb[None, :, :3] - BOX_TOLERANCE_MM), axis=2).any(axis=1)
        return sf, (slab | touch).tolist()

    # A holder with a cutter goes in whole, with it: the cutter splits its faces (a shared hole wall).
    tool_faces = [("holder", k, near(h, c is not None)) for k, (h, c) in enumerate(zip(holders, cutters))] + \
                 [("cutter", k, near(c, True)) for k, c in enumerate(cutters) if c is not None]
    times["select"] = time.perf_counter() - t

    t = time.perf_counter()
    op = BOPAlgo_Builder()
    op.AddArgument(compound(local_faces))
    for _, _, (sf, split) in tool_faces:
        op.AddArgument(compound([f for f, s in zip(sf, split) if s]))
    for f in planes:
        op.AddArgument(f)
    op.SetRunParallel(True)
    op.SetUseOBB(True)
    op.Perform()
    if op.HasErrors():
        raise LocalSplitError("local split: OCCT's general fuse failed")
    times["fuse"] = time.perf_counter() - t

    t = time.perf_counter()
    # Every split piece once, with where it came from: ("lattice", -1), ("holder", k), ("cutter", k), ("cap", k).
    pieces = TopTools_IndexedMapOfShape()
    origin: dict[int, set] = {}

    whole: dict[int, int] = {}  # piece index -> the local lattice face it is, unsplit

    def add(face, tag, split=True):
        images = _images(op, face) if split else [face]
        for part in images:
            i = pieces.Add(part)
            origin.setdefault(i, set()).add(tag)
        return i if len(images) == 1 and images[0] is face else None

    for j, f in enumerate(local_faces):
        i = add(f, ("lattice", -1))
        if i is not None:
            whole[i - 1] = int(local_idx[j])
    for kind, k, (sf, split) in tool_faces:
        for f, s in zip(sf, split):
            add(f, (kind, k), s)
    for k, f in enumerate(planes):
        add(f, ("cap", k))
    count = pieces.Extent()
    parts = [TopoDS.Face_s(pieces.FindKey(i)) for i in range(1, count + 1)]
    tags = [origin[i] for i in range(1, count + 1)]
    pts = _inner_points(parts, IntTools_Context())
    h = (pts - p0) @ n
    depth = lattice_depth(bars, pts)
    # Each piece against every holder and cutter but the ones it comes from (it is on their boundary):
    # the deepest state over them (ON beats IN beats OUT).
    in_holder, in_cutter = np.zeros(count, np.int8), np.zeros(count, np.int8)
    for kind, solids, states in (("holder", holder_solids, in_holder), ("cutter", cutter_solids, in_cutter)):
        for k, s in enumerate(solids):
            if s is None:
                continue
            others = np.array([(kind, k) not in tg for tg in tags])
            states[others] = np.maximum(states[others], s.state(pts[others]))
    kinds = [{k for k, _ in tg} for tg in tags]
    # A lattice, holder or cutter piece's point is tested against the lattice; it may not lie on its boundary.
    on_lattice = (np.abs(depth) < CLASSIFY_TOLERANCE_MM) & np.array(["lattice" not in k for k in kinds])
    if on_lattice.any():
        raise LocalSplitError("local split: a split face lies on the lattice's boundary",
                              _holders_at(holder_boxes, pts[on_lattice]))
    times["classify"] = time.perf_counter() - t

    t = time.perf_counter()
    inside_lattice = depth > 0
    boundary = []  # (face oriented for the union, side: +1 top, -1 bottom, 0 gap, from the lattice?)
    caps: dict[int, list] = {0: [], 1: []}
    kept = [False] * count
    boundary_part: list[int] = []  # the piece index of each boundary entry
    for i, (face, kind) in enumerate(zip(parts, kinds)):
        if "cap" in kind:
            if len(kind) > 1 or in_holder[i] == ON or in_cutter[i] == ON:
                raise LocalSplitError("local split: a face lies in a split plane",
                                      _holders_at(holder_boxes, pts[i:i + 1]))
            k = next(iter(tags[i]))[1]
            if (inside_lattice[i] or in_holder[i] == IN) and in_cutter[i] == OUT:
                caps[k].append(_reversed(face) if k == 0 else face)  # outward: towards the gap
            continue
        if "holder" in kind and ("cutter" in kind or in_cutter[i] == ON):
            # A hole wall (shared with the cutter): bounds the hole wherever it is.
            keep, oriented = True, face
        elif "holder" in kind:
            keep, oriented = not inside_lattice[i] and in_cutter[i] == OUT and in_holder[i] == OUT, face
            if in_holder[i] == ON:
                raise LocalSplitError("local split: two holders touch", _holders_at(holder_boxes, pts[i:i + 1]))
        elif "cutter" in kind:
            # Inside the lattice: a bar through a hole; on a holder: the holder's own hole wall.
            keep, oriented = (inside_lattice[i] or in_holder[i] == IN) and in_cutter[i] == OUT, _reversed(face)
        else:  # the lattice
            if in_holder[i] == ON or in_cutter[i] == ON:
                raise LocalSplitError("local split: a lattice face touches a holder without crossing it",
                                      _holders_at(holder_boxes, pts[i:i + 1]))
            keep, oriented = in_holder[i] == OUT and in_cutter[i] == OUT, face
        kept[i] = keep
        if keep:
            side = 0 if abs(h[i]) < half else (1 if h[i] > 0 else -1)
            boundary.append((oriented, side, "lattice" in kind))
            boundary_part.append(i)
    unfused = tuple(k for k in range(len(holders))
                    if not any(inside_lattice[i] for i, tg in enumerate(tags) if ("holder", k) in tg))
    times["keep"] = time.perf_counter() - t

    t = time.perf_counter()
    sides = np.array([s for _, s, _ in boundary], int)
    groups, side_lists = {}, {}
    for name, sign, far_mask, cap in (("top", 1, far_top, 0), ("bottom", -1, far_bottom, 1)):
        far_idx = np.nonzero(far_mask)[0].tolist()
        mine = [k for k, s in enumerate(sides.tolist()) if s == sign]
        side_lists[name] = (far_idx, mine, cap)
        groups[name] = _components([faces[i] for i in far_idx] + [boundary[k][0] for k in mine] + caps[cap],
                                   holder_boxes)
    new = compound([f for f, _, _ in boundary] + caps[0] + caps[1])
    if not BRepCheck_Analyzer(new, True, True).IsValid():
        raise LocalSplitError("local split: BRepCheck finds a split face invalid")
    times["assemble"] = time.perf_counter() - t

    t = time.perf_counter()
    # A local lattice face the fuse left whole adds what the B-rep builder measured; the rest is integrated.
    piece_vol = np.zeros(len(boundary))
    known = np.array([boundary_part[k] in whole and face_volumes is not None for k in range(len(boundary))], bool)
    if known.any():
        piece_vol[known] = np.asarray(face_volumes, float)[[whole[boundary_part[k]] for k in np.nonzero(known)[0]]]
    piece_vol[~known] = _face_volumes([boundary[k][0] for k in np.nonzero(~known)[0].tolist()], PIECE_REL_ERROR)
    cap_vol = {k: _face_volumes(v, PIECE_REL_ERROR) for k, v in caps.items()}
    if face_volumes is not None and len(face_volumes) == len(faces):
        lattice_vol = np.asarray(face_volumes, float)
    else:
        lattice_vol = np.zeros(len(faces))
        lattice_vol[far] = _face_volumes([faces[i] for i in np.nonzero(far)[0].tolist()], FAR_REL_ERROR)
        lattice_vol[local] = _face_volumes(local_faces, FAR_REL_ERROR)
    far_vol = np.where(far, lattice_vol, 0.0)
    dropped_lattice = [f for f, kind, keep in zip(parts, kinds, kept) if kind == {"lattice"} and not keep]
    kept_lattice = np.array([is_lattice for _, _, is_lattice in boundary], bool)
    # The union without the gap: the lattice's volume, less its local pieces inside holders and
    # cutters, plus the holders' and cutters' pieces on the union's boundary. Its difference from
    # top + bottom + gap + crumbs is that of the local faces from their pieces.
    unsplit = float(lattice_vol.sum() - _face_volumes(dropped_lattice, PIECE_REL_ERROR).sum()
                    + piece_vol[~kept_lattice].sum())
    gap = float(piece_vol[sides == 0].sum() - cap_vol[0].sum() - cap_vol[1].sum())
    out, volumes, dropped, near = {}, {}, {}, {}
    for name, (far_idx, mine, cap) in side_lists.items():
        side_faces = [faces[i] for i in far_idx] + [boundary[k][0] for k in mine] + caps[cap]
        side_vols = np.concatenate([far_vol[far_idx], piece_vol[mine], cap_vol[cap]])
        index = {id(f): v for f, v in zip(side_faces, side_vols)}
        solids = sorted(((g, float(sum(index[id(f)] for f in g))) for g in groups[name]), key=lambda s: -s[1])
        main, rest = solids[0], [v for _, v in solids[1:]]
        if main[1] <= 0:
            raise LocalSplitError(f"local split: {name} has no volume")
        if rest and max(rest) > max_fragment_fraction * main[1]:
            raise LocalSplitError(f"the split leaves {name} in {len(solids)} pieces; the second is {max(rest):.1f} mm3 "
                             f"({100 * max(rest) / main[1]:.1f} % of the main one), too large to drop")
        out[name] = _solid(main[0])
        volumes[name] = main[1]
        dropped[name] = rest
        near[name] = [boundary[k][0] for k in mine] + caps[cap]
    times["volumes"] = time.perf_counter() - t
    return LocalSplit(out["top"], out["bottom"], volumes, unsplit, gap, dropped, len(local_faces), len(faces),
                      unfused, near, {k: round(v, 3) for k, v in times.items()})
