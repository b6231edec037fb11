"""Stage 1: load a scan (STL/OBJ/PLY), find its units, repair it, pick the limb.

Real scans come with every defect a triangle soup can have. In this order:

1. MeshLab's cleaning filters: duplicate vertices merged, duplicate and
   zero-area faces removed, non-manifold edges split apart
   (:func:`split_non_manifold_edges`; faces removed where splitting does not
   mend them), non-manifold vertices split. Each filter's
   effect is counted (:class:`ScanRepair`).
2. The connected pieces are measured by shape: extents along their principal
   axes (length >= width >= thickness). A body segment is elongated (length >=
   ``MIN_ELONGATION`` widths), not flat (thickness >= ``MIN_FLATNESS`` widths,
   so a table plate or a flap is not one) and not a box (convex hull below
   ``MAX_BOX_FILL`` of its extent box, so a cube is not one), and in mm its
   length and width lie in ``LIMB_LENGTH_MM`` and ``LIMB_WIDTH_MM``.
3. Units: ``auto`` tries mm, cm, m and inches on the limb-shaped pieces and
   takes the one unit in which one of them is the size of a body segment.
   When inches and one metric unit both fit (cm and inches, 2.54x apart, often
   do), the metric unit is taken: scanners and their software write mm, cm or
   m, so an inch file is the rare one and needs ``units="in"``. No plausible
   unit, or two metric ones (mm and cm both fit a limb 80-120 units long), is
   an error listing the size each unit gives.
4. The limb is the largest limb-like piece (shape, and size under ``auto``; given
   units are trusted for size); a second limb-like piece of at
   least ``SECOND_LIMB_AREA`` of its area is an error rather than a silent
   choice. Every other piece (debris, plates, loose text) is dropped.
5. Winding made coherent, oriented outward, holes up to ``SMALL_HOLE_PERIMETER_MM``
   around filled; larger holes are the scan's open cuts (rims), which
   the offset stage caps (MeshLab's hole filling may close a large rim next to
   a small hole: then the small ones get fans of their own). A piece that
   encloses too little volume for its area (``MIN_MEAN_THICKNESS_MM``) is a thin
   shell, a cast or socket scanned inside and out: its outer wall is kept
   (:func:`outer_wall`; its inner wall would be splinted too), counted and
   reasoned in ``ScanRepair.shell_faces_removed`` and ``shell_reason``, or it
   is refused when its walls do not part.
6. Scans above ``DENSE_FACES`` triangles are decimated to that many (quadric
   edge collapse, rims kept), so later stages' time follows the limb's size,
   not the scanner's resolution.

The mesh returned is in mm, in a frame of work near the origin. Before any
repair the scan is moved by its bounding-box centre rounded to a power of ten
at least twice its size (:func:`snap_frame`; ``ScanRepair.origin_mm`` is that
move in mm) and its coordinates are rounded to 2**-20 of that power of ten
(about 1 um on a limb in mm): a scan near its file's origin stays in place, and
the same scan moved by a multiple of that power of ten (1 km, say) gets
bit-identical coordinates of work, so every later stage gives it the same
lattice, in the same time; the B-rep keeps its tolerances near the origin. The
pipeline moves its outputs back.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import igl
import numpy as np
import pymeshlab
import trimesh

from ..errors import InputError

SCAN_SUFFIXES = (".stl", ".obj", ".ply")
UNIT_SCALE = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
METRIC_UNITS = ("mm", "cm", "m")  # preferred under auto when inches fit too
# A body segment worth a splint: a hand with forearm is ~80 mm wide and ~300 mm
# long, a whole leg ~1,000 mm long; a finger is too small for this lattice.
LIMB_LENGTH_MM = (80.0, 1200.0)
LIMB_WIDTH_MM = (25.0, 400.0)
# Longest bounding-box side a scan in given units may have (checked by the pipeline).
LIMB_LENGTH_RANGE_MM = (40.0, 1500.0)
MIN_ELONGATION = 1.3  # length / width; dev scans 1.56-3.1, a cube 1.0
MIN_FLATNESS = 0.25  # thickness / width; dev scans 0.53-0.86, a plate or flap ~0
MAX_BOX_FILL = 0.8  # hull volume / extent box volume; dev scans 0.38-0.53, a box 1.0
SECOND_LIMB_AREA = 0.3  # a second limb-like piece this large (area ratio) is refused
MIN_PIECE_AREA = 0.01  # pieces below this fraction of the total area are debris, not measured
# Holes up to this perimeter (about 10 mm across) are filled; larger ones are open cuts.
SMALL_HOLE_PERIMETER_MM = 30.0
DENSE_FACES = 200_000
# Twice the enclosed volume over the area: about the radius of a tube-shaped limb (dev scans 22-69 mm);
# a thin-walled cast or socket scanned inside and out encloses only its wall (2.3 mm on the dev set).
MIN_MEAN_THICKNESS_MM = 8.0
# A thin shell's walls meet at its rims in creases this sharp (degrees) or sharper; its walls are smooth.
SHELL_CREASE_DEG = 60.0
# A wall is a sheet of at least this share of the shell's area.
SHELL_WALL_AREA = 0.2
FRAME_QUANTUM = 2.0**-20  # coordinates of work are rounded to this fraction of the frame's step


@dataclass(frozen=True)
class ScanRepair:
    """What loading did to the scan (counts of elements removed or changed)."""

    units: str  # unit the file was read in ("scale" when scale_mm_per_unit was given)
    units_inferred: bool
    scale_to_mm: float
    merged_vertices: int
    removed_degenerate_faces: int
    removed_duplicate_faces: int
    non_manifold_edges: int  # edges in more than two faces, split apart
    non_manifold_edge_faces_removed: int  # faces removed where splitting left such edges
    non_manifold_vertices_split: int  # vertices added by splitting non-manifold vertices
    dropped_components: int  # pieces other than the limb (debris, plates, text)
    dropped_faces: int
    filled_holes: int
    open_rims: int  # boundary loops left open (the scan's cuts)
    fixed_winding: bool
    flipped_normals: bool
    decimated_from_faces: int  # face count before decimation, 0 when not decimated
    watertight: bool
    limb_extent_mm: tuple[float, float, float]  # length, width, thickness along principal axes
    origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # file-frame position of the local origin
    unit_sizes_mm: dict = field(default_factory=dict)  # auto: limb length x width in each unit
    shell_faces_removed: int = 0  # a thin shell (a cast scanned inside and out): faces of all but its outer wall
    shell_reason: str = ""  # why and how the outer wall was taken, when it was

    def as_dict(self) -> dict:
        return self.__dict__.copy()


@dataclass(frozen=True)
class PieceShape:
    """A connected piece's principal extents (file units) and shape tests."""

    area: float
    extent: tuple[float, float, float]  # length >= width >= thickness
    box_fill: float

    @property
    def limb_shaped(self) -> bool:
        length, width, thick = self.extent
        return (width > 0 and length >= MIN_ELONGATION * width and thick >= MIN_FLATNESS * width
                and self.box_fill <= MAX_BOX_FILL)

    def plausible(self, scale: float) -> bool:
        """Limb-shaped and the size of a body segment when one unit is ``scale`` mm."""
        length, width, _ = (scale * e for e in self.extent)
        return (self.limb_shaped and LIMB_LENGTH_MM[0] <= length <= LIMB_LENGTH_MM[1]
                and LIMB_WIDTH_MM[0] <= width <= LIMB_WIDTH_MM[1])

    def why_not(self) -> str:
        length, width, thick = self.extent
        if width <= 0 or thick < MIN_FLATNESS * width:
            return "it is flat"
        if length < MIN_ELONGATION * width:
            return f"it is not elongated (length {length / width:.2f} x its width)"
        if self.box_fill > MAX_BOX_FILL:
            return f"it is box-shaped (fills {100 * self.box_fill:.0f} % of its bounding box)"
        return ""


def piece_shape(mesh: trimesh.Trimesh) -> PieceShape:
    """Principal extents (area-weighted PCA of the faces) and hull fill of one piece."""
    centres = mesh.triangles_center
    area = float(mesh.area)
    w = mesh.area_faces / area if area > 0 else np.full(len(centres), 1 / len(centres))
    origin = w @ centres
    d = centres - origin
    _, vecs = np.linalg.eigh((d * w[:, None]).T @ d)
    ext = np.ptp((mesh.vertices - origin) @ vecs[:, ::-1], axis=0)
    try:
        hull = float(mesh.convex_hull.volume)
    except Exception:  # a flat or degenerate piece has no 3D hull
        hull = 0.0
    box = float(np.prod(ext))
    return PieceShape(area, tuple(float(e) for e in ext), hull / box if box > 0 else 0.0)


def infer_units(shapes: list[PieceShape]) -> str:
    """The one unit in which a limb-shaped piece is the size of a body segment.

    Metric is preferred when inches fit too (see the module docstring). Raises
    ValueError naming the size each unit gives when none or two metric units fit.
    """
    limbs = [s for s in shapes if s.limb_shaped]
    if not limbs:
        biggest = max(shapes, key=lambda s: s.area)
        raise ValueError(f"not a limb in any unit: its largest piece "
                         f"({' x '.join(f'{e:.4g}' for e in biggest.extent)} in file units) is no "
                         f"body segment, {biggest.why_not()}")
    fits = [u for u, scale in UNIT_SCALE.items() if any(s.plausible(scale) for s in limbs)]
    metric = [u for u in fits if u in METRIC_UNITS]
    if len(fits) == 1:
        return fits[0]
    if len(fits) > 1 and len(metric) == 1:
        return metric[0]  # cm and inches both fit (2.54x apart): scanners write metric units
    main = max(limbs, key=lambda s: s.area)
    sizes = ", ".join(f"{u}: {scale * main.extent[0]:.4g} x {scale * main.extent[1]:.4g} mm"
                      for u, scale in UNIT_SCALE.items())
    rng = (f"a body segment is {LIMB_LENGTH_MM[0]:g}-{LIMB_LENGTH_MM[1]:g} mm long and "
           f"{LIMB_WIDTH_MM[0]:g}-{LIMB_WIDTH_MM[1]:g} mm wide")
    if not fits:
        raise ValueError(f"size fits no unit: the limb would be {sizes} (length x width); {rng}; "
                         f"pass --scale MM_PER_UNIT (or --units)")
    raise ValueError(f"units are ambiguous: {' and '.join(metric)} both give a plausible limb ({sizes}); "
                     f"pass --units {metric[0]} or --units {metric[1]} (or --scale MM_PER_UNIT)")


def snap_frame(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, np.ndarray]:
    """``mesh`` moved near the origin with its coordinates rounded, and the move (file units).

    The move is the bounding-box centre rounded to a multiple of ``step``, the
    power of ten at least twice the largest extent, so a scan within half a step
    of its origin is not moved; coordinates are then rounded to
    ``FRAME_QUANTUM * step``. Both are exact in floating point for a scan and
    that scan moved by a multiple of ``step``, which is what makes the frame of
    work independent of where the scan lies.
    """
    v = np.asarray(mesh.vertices, float)
    lo, hi = v.min(axis=0), v.max(axis=0)
    extent = float(np.max(hi - lo))
    step = 10.0 ** np.ceil(np.log10(2.0 * extent)) if extent > 0 else 1.0
    shift = np.round(0.5 * (lo + hi) / step) * step
    quantum = FRAME_QUANTUM * step
    snapped = np.round((v - shift) / quantum) * quantum
    return trimesh.Trimesh(snapped, np.asarray(mesh.faces), process=False), shift


def load_mesh(path: str | os.PathLike) -> trimesh.Trimesh:
    """Read a triangle mesh, raising :class:`InputError` naming the file on any problem."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    if path.suffix.lower() not in SCAN_SUFFIXES:
        raise InputError(path, f"unsupported format {path.suffix!r}; expected one of {SCAN_SUFFIXES}")
    if path.stat().st_size == 0:
        raise InputError(path, "file is empty")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many exception types on bad files
        raise InputError(path, f"cannot be read as a mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InputError(path, "holds no triangles (a point cloud or an empty mesh is not a scan)")
    if not np.isfinite(loaded.vertices).all():
        raise InputError(path, "has non-finite vertex coordinates")
    return loaded


def _meshset(mesh: trimesh.Trimesh) -> pymeshlab.MeshSet:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32)))
    return ms


def _trimesh(ms: pymeshlab.MeshSet) -> trimesh.Trimesh:
    out = ms.current_mesh()
    return trimesh.Trimesh(out.vertex_matrix(), out.face_matrix(), process=False)


def split_non_manifold_edges(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """``mesh`` cut apart along its non-manifold edges (edges of three or more faces).

    The pieces connected through edges of exactly two faces (trimesh's face
    adjacency) get their own copies of the vertices they share with other
    pieces, so a flap, disc or shell meeting the limb at an edge or a vertex
    becomes a separate piece with all its faces (MeshLab's "Split Vertices"
    does the same, but grows the vertex count without bound on scans with
    thousands of such edges: 19 k -> 22 M vertices on a foot scan).
    """
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    corners = np.column_stack([np.repeat(labels, 3), np.asarray(mesh.faces).ravel()])
    unique, inverse = np.unique(corners, axis=0, return_inverse=True)
    return trimesh.Trimesh(np.asarray(mesh.vertices)[unique[:, 1]], inverse.reshape(-1, 3), process=False)


def clean(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, dict]:
    """MeshLab's cleaning filters, in order, each counted; the result is 2-manifold."""
    ms = _meshset(mesh)

    def counts() -> tuple[int, int]:
        m = ms.current_mesh()
        return m.vertex_number(), m.face_number()

    done = {}
    v0, f0 = counts()
    ms.meshing_remove_duplicate_vertices()
    done["merged_vertices"] = v0 - counts()[0]
    f0 = counts()[1]
    ms.meshing_remove_duplicate_faces()
    done["removed_duplicate_faces"] = f0 - counts()[1]
    f0 = counts()[1]
    ms.meshing_remove_null_faces()
    done["removed_degenerate_faces"] = f0 - counts()[1]
    ms.meshing_remove_unreferenced_vertices()
    # Split first: it separates flaps, discs and loose shells meeting the limb at
    # an edge and keeps their faces; edges it leaves non-manifold (three faces of
    # one piece) lose faces.
    done["non_manifold_edges"] = int(ms.get_topological_measures()["non_two_manifold_edges"])
    if done["non_manifold_edges"]:
        ms = _meshset(split_non_manifold_edges(_trimesh(ms)))
    f0 = counts()[1]
    ms.meshing_repair_non_manifold_edges(method="Remove Faces")
    done["non_manifold_edge_faces_removed"] = f0 - counts()[1]
    ms.meshing_remove_unreferenced_vertices()
    done["non_manifold_vertices_split"] = _split_non_manifold_vertices(ms)
    return _trimesh(ms), done


def _split_non_manifold_vertices(ms: pymeshlab.MeshSet, rounds: int = 12) -> int:
    """MeshLab's non-manifold vertex split, repeated until none is left (one pass
    mends only some where fans of one piece meet: 141 -> 51 -> 32 ... on a foot
    scan); returns the vertices added."""
    v0 = ms.current_mesh().vertex_number()
    for _ in range(rounds):
        if ms.get_topological_measures()["non_two_manifold_vertices"] == 0:
            break
        ms.meshing_repair_non_manifold_vertices()
    ms.meshing_remove_unreferenced_vertices()
    return ms.current_mesh().vertex_number() - v0


def _pieces(mesh: trimesh.Trimesh) -> tuple[list[trimesh.Trimesh], int]:
    """The connected pieces (by shared edges) of at least ``MIN_PIECE_AREA`` of the
    area, largest first (at least the largest), and how many pieces there are in all."""
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    areas = np.bincount(labels, mesh.area_faces)
    order = np.lexsort((np.arange(len(areas)), -areas))
    keep = [k for k in order if areas[k] >= MIN_PIECE_AREA * areas.sum()] or [order[0]]
    return [mesh.submesh([np.flatnonzero(labels == k)], append=True, repair=False) for k in keep], len(areas)


def boundary_components(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Directed boundary edges (following the faces' winding) and a component label for each.

    A component is one rim (or hole); rims meeting at a vertex share a component.
    """
    edges = mesh.edges  # directed, per face
    once = np.zeros(len(edges), bool)
    once[trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)] = True
    boundary = edges[once]  # in face order
    if len(boundary) == 0:
        return boundary, np.zeros(0, np.int64)
    labels = trimesh.graph.connected_component_labels(boundary, node_count=len(mesh.vertices))
    _, comp = np.unique(labels[boundary[:, 0]], return_inverse=True)
    return boundary, comp.ravel()


def _boundary_loops(mesh: trimesh.Trimesh) -> np.ndarray:
    """Perimeter of each rim or hole, mm (file units before scaling)."""
    boundary, comp = boundary_components(mesh)
    if len(boundary) == 0:
        return np.zeros(0)
    v = np.asarray(mesh.vertices)
    return np.bincount(comp, np.linalg.norm(v[boundary[:, 1]] - v[boundary[:, 0]], axis=1))


def fan_caps(mesh: trimesh.Trimesh, only: np.ndarray | None = None) -> tuple[trimesh.Trimesh, int]:
    """``mesh`` with every rim closed by a fan of triangles to the rim's centroid.

    Needs no manifold rim (each boundary edge gets its own triangle), so it also
    closes rims that touch at a vertex; with ``only`` (a mask over the rims in
    :func:`boundary_components`' order) just those. Returns (capped mesh, triangles added).
    """
    boundary, comp = boundary_components(mesh)
    if only is not None and len(boundary):
        keep = np.asarray(only, bool)[comp]
        boundary, comp = boundary[keep], np.unique(comp[keep], return_inverse=True)[1].ravel()
    if len(boundary) == 0:
        return mesh, 0
    v = np.asarray(mesh.vertices, float)
    n_comp = int(comp.max()) + 1
    weight = np.bincount(comp, minlength=n_comp).astype(float)
    centre = np.stack([np.bincount(comp, v[boundary[:, 0], c], n_comp) for c in range(3)], 1) / weight[:, None]
    apex = len(v) + comp
    faces = np.column_stack([boundary[:, 1], boundary[:, 0], apex])
    capped = trimesh.Trimesh(np.vstack([v, centre]), np.vstack([mesh.faces, faces]), process=False)
    return capped, len(faces)


def _orient_and_fill(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, dict]:
    """Coherent winding, small holes filled, normals outward (mesh in mm)."""
    consistent = bool(mesh.is_winding_consistent)
    ms = _meshset(mesh)
    if not consistent:
        ms.meshing_re_orient_faces_coherently()
    out = _trimesh(ms)
    perimeters = _boundary_loops(out)
    small = perimeters <= SMALL_HOLE_PERIMETER_MM
    filled = 0
    if small.any():
        # Fill only the small holes: select the faces along their boundaries.
        boundary, comp = boundary_components(out)
        on_small = np.zeros(len(out.vertices), bool)
        on_small[boundary[small[comp]].ravel()] = True
        quality = on_small[out.faces].any(axis=1).astype(float)
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(np.asarray(out.vertices, float), np.asarray(out.faces, np.int32),
                                   f_scalar_array=quality))
        try:
            ms.compute_selection_by_condition_per_face(condselect="fq > 0.5")
            ms.meshing_close_holes(maxholesize=len(boundary) + 1, selected=True,
                                   newfaceselected=False, selfintersection=False)
            # Filling next to a pinched vertex can leave a non-manifold edge or vertex.
            if ms.get_topological_measures()["non_two_manifold_edges"]:
                ms.meshing_repair_non_manifold_edges(method="Remove Faces")
            _split_non_manifold_vertices(ms)
            candidate = _trimesh(ms)
            left = _boundary_loops(candidate)
            # MeshLab may close a large rim too when it shares a face with a small hole's selection (a cast's
            # window next to a pin hole): then the small holes get fans of their own instead.
            if np.count_nonzero(left > SMALL_HOLE_PERIMETER_MM) < np.count_nonzero(~small):
                candidate = fan_caps(out, only=small)[0]
                left = _boundary_loops(candidate)
            filled = len(perimeters) - len(left)
            out = candidate
        except pymeshlab.PyMeshLabException:
            filled = 0  # MeshLab refuses rims it cannot walk; the offset's fans close them
    # Outward: the volume enclosed once every rim is capped is positive.
    volume = out.volume if out.is_watertight else fan_caps(out)[0].volume
    flipped = volume < 0
    if flipped:
        out.invert()
    return out, {"fixed_winding": not consistent, "filled_holes": int(filled), "flipped_normals": bool(flipped),
                 "open_rims": len(_boundary_loops(out))}


def _decimate(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int]:
    if len(mesh.faces) <= DENSE_FACES:
        return mesh, 0
    ms = _meshset(mesh)
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=DENSE_FACES, preserveboundary=True,
                                                preservenormal=True, preservetopology=True,
                                                optimalplacement=True, qualitythr=0.3)
    return _trimesh(ms), len(mesh.faces)


def outer_wall(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, dict] | None:
    """The outer wall of a thin shell (a cast or positive scanned inside and out), or None.

    Such a shell is two nested sheets, the outer and the inner surface of its
    wall, joined at its rims by narrow bands that meet both in sharp creases.
    Cut along every crease sharper than :data:`SHELL_CREASE_DEG` (trimesh's
    face adjacency angles), the surface falls apart into its sheets and the
    bands; the walls are the sheets of at least :data:`SHELL_WALL_AREA` of the
    area. The outer one is the wall that encloses the others (generalised
    winding number, libigl's fast winding number of the wall with its open
    rims capped, above one half at their faces): not the larger, as the inner
    wall with a flap or fold can be. Returns the outer wall and facts (the
    walls' areas, the share of the others it encloses), or None when the
    shell does not part into two nested walls.
    """
    adjacency = mesh.face_adjacency[mesh.face_adjacency_angles < np.radians(SHELL_CREASE_DEG)]
    labels = trimesh.graph.connected_component_labels(adjacency, node_count=len(mesh.faces))
    areas = np.bincount(labels, mesh.area_faces)
    walls = [int(k) for k in np.argsort(-areas, kind="stable") if areas[k] >= SHELL_WALL_AREA * areas.sum()]
    if len(walls) < 2:
        return None
    sheets = [mesh.submesh([np.flatnonzero(labels == k)], append=True, repair=False) for k in walls]
    enclosed = []
    for i, sheet in enumerate(sheets):
        capped = fan_caps(sheet)[0]
        others = [o for j, o in enumerate(sheets) if j != i]
        centres = np.concatenate([o.triangles_center for o in others])
        weights = np.concatenate([o.area_faces for o in others])
        w = igl.fast_winding_number(np.asarray(capped.vertices, float), np.asarray(capped.faces, np.int64),
                                    np.ascontiguousarray(centres, dtype=float))
        enclosed.append(float(weights[np.abs(w) > 0.5].sum() / weights.sum()))
    best = int(np.argmax(enclosed))
    if enclosed[best] < 0.5:
        return None
    outer = sheets[best]
    outer.remove_unreferenced_vertices()
    return outer, {"walls": len(walls), "wall_areas_cm2": [round(float(areas[k]) / 100, 1) for k in walls],
                   "enclosed_share": round(enclosed[best], 3)}


def load_scan(path: str | os.PathLike, units: str = "auto",
              scale_mm_per_unit: float | None = None) -> tuple[trimesh.Trimesh, ScanRepair]:
    """Load and repair a scan; returned in mm, centred (see the module docstring).

    Args:
        path: STL, OBJ or PLY file.
        units: ``mm``, ``cm``, ``m``, ``in`` or ``auto`` (inferred from the limb's size).
        scale_mm_per_unit: mm per file unit, for unitless files; overrides ``units``.

    Raises:
        InputError: naming the file, for a missing, empty, unreadable or
            non-mesh file, a size that fits no unit or several, no limb-like
            piece or two of them.
    """
    path = Path(path)
    mesh = load_mesh(path)
    return prepare_scan(mesh, units, source=path, scale_mm_per_unit=scale_mm_per_unit)


def prepare_scan(mesh: trimesh.Trimesh, units: str = "auto", source: str | os.PathLike = "<mesh>",
                 scale_mm_per_unit: float | None = None) -> tuple[trimesh.Trimesh, ScanRepair]:
    """Units, repair and limb choice of ``mesh`` (the part of :func:`load_scan` after reading)."""
    if units not in ("auto", *UNIT_SCALE):
        raise ValueError(f"units must be auto, {', '.join(UNIT_SCALE)}, got {units!r}")
    if scale_mm_per_unit is not None and not scale_mm_per_unit > 0:
        raise ValueError(f"scale_mm_per_unit must be > 0, got {scale_mm_per_unit}")
    mesh, shift = snap_frame(mesh)
    cleaned, done = clean(mesh)
    if len(cleaned.faces) == 0:
        raise InputError(source, "no triangles left after removing degenerate and duplicate faces")
    measured, n_pieces = _pieces(cleaned)
    shapes = [piece_shape(p) for p in measured]
    inferred = scale_mm_per_unit is None and units == "auto"
    sizes: dict = {}
    if scale_mm_per_unit is not None:
        units, scale = "scale", float(scale_mm_per_unit)
    elif inferred:
        try:
            units = infer_units(shapes)
        except ValueError as exc:
            raise InputError(source, str(exc)) from None
        scale = UNIT_SCALE[units]
    else:
        scale = UNIT_SCALE[units]
    # Given units or scale are trusted for size; the shape must still be a limb's.
    limbs = [i for i, s in enumerate(shapes) if (s.plausible(scale) if inferred else s.limb_shaped)]
    if not limbs:
        s = shapes[0]
        why = s.why_not() or (f"{scale * s.extent[0]:.4g} x {scale * s.extent[1]:.4g} mm is not the size "
                              f"of a body segment ({LIMB_LENGTH_MM[0]:g}-{LIMB_LENGTH_MM[1]:g} mm long, "
                              f"{LIMB_WIDTH_MM[0]:g}-{LIMB_WIDTH_MM[1]:g} mm wide); check --units/--scale")
        raise InputError(source, f"no piece of the scan is a limb: the largest, "
                                 f"{' x '.join(f'{scale * e:.4g}' for e in s.extent)} mm, {why}")
    main = limbs[0]  # pieces are sorted by area
    rivals = [i for i in limbs[1:] if shapes[i].area >= SECOND_LIMB_AREA * shapes[main].area]
    if rivals:
        desc = "; ".join(f"{' x '.join(f'{scale * e:.0f}' for e in shapes[i].extent)} mm"
                         for i in [main, *rivals])
        raise InputError(source, f"holds {1 + len(rivals)} limb-like pieces ({desc}); a scan must hold one "
                                 f"limb: remove the others from the file")
    limb = measured[main]
    done["dropped_components"] = n_pieces - 1
    done["dropped_faces"] = int(len(cleaned.faces) - len(limb.faces))
    limb.remove_unreferenced_vertices()
    if scale != 1.0:
        limb.apply_scale(scale)
    limb, oriented = _orient_and_fill(limb)
    enclosed = limb.volume if limb.is_watertight else fan_caps(limb)[0].volume
    thickness = 2.0 * enclosed / limb.area
    # Only a limb-sized piece can be told a shell: at wrong units every piece is "thin", and the size
    # check after loading names the units.
    shell: dict = {}
    if thickness < MIN_MEAN_THICKNESS_MM and shapes[main].plausible(scale):
        refusal = (f"the limb piece is a thin shell: it encloses {enclosed / 1000:.0f} cm3 with "
                   f"{limb.area / 100:.0f} cm2 of surface ({thickness:.1f} mm thick on average, a limb "
                   f"is {MIN_MEAN_THICKNESS_MM:g} mm or more), like a cast or socket scanned inside "
                   f"and out")
        wall = outer_wall(limb)
        if wall is None:
            raise InputError(source, f"{refusal}, and its walls do not part into an outer and an inner one: give "
                                     f"the scan of the limb itself (or of the shell's outside only)")
        outer, facts = wall
        outer, oriented = _orient_and_fill(outer)
        kept = outer.volume if outer.is_watertight else fan_caps(outer)[0].volume
        if 2.0 * kept / outer.area < MIN_MEAN_THICKNESS_MM:
            raise InputError(source, f"{refusal}, and its outer wall alone is thin too "
                                     f"({2.0 * kept / outer.area:.1f} mm): give the scan of the limb itself")
        shell = {"shell_faces_removed": int(len(limb.faces) - len(outer.faces)),
                 "shell_reason": (f"a thin shell ({thickness:.1f} mm thick on average: a cast or positive scanned "
                                  f"inside and out): its outer wall kept ({facts['walls']} walls parted at creases "
                                  f"sharper than {SHELL_CREASE_DEG:g} deg, areas {facts['wall_areas_cm2']} cm2; the "
                                  f"one kept encloses {100 * facts['enclosed_share']:.0f} % of the others)")}
        limb = outer
    limb, decimated_from = _decimate(limb)
    if len(limb.faces) < 100:
        raise InputError(source, f"only {len(limb.faces)} triangles after repair: not a scan")
    if inferred:
        s = shapes[main]
        sizes = {u: [round(k * s.extent[0], 1), round(k * s.extent[1], 1)] for u, k in UNIT_SCALE.items()}
    return limb, ScanRepair(units=units, units_inferred=inferred, scale_to_mm=scale, **done, **oriented,
                            decimated_from_faces=decimated_from, watertight=bool(limb.is_watertight),
                            limb_extent_mm=tuple(round(e, 3) for e in (piece_shape(limb).extent if shell else
                                                                       (scale * e for e in shapes[main].extent))),
                            origin_mm=tuple(float(c) for c in scale * shift), unit_sizes_mm=sizes, **shell)
