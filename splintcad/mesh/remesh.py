"""Stage 4: remesh the trimmed patch into a triangle lattice of the wanted strut spacing.

MeshLab's isotropic explicit remeshing (split long edges, collapse short ones,
flip towards valence 6, tangential smoothing, reprojection onto the patch)
gives near-equilateral triangles, but it never collapses a rim edge, and the
plane cuts leave rims of 1 mm edges. So:

1. decimation, rims allowed to collapse, down to about the face count of the
   target spacing (this also makes step 2 fast): libigl's shortest-edge
   collapse down to ``COARSE_FACTOR`` x that count (fast, keeps the patch
   manifold), then MeshLab's quadric edge collapse the rest of the way. Done
   once per call: the target corrections and retries below start from it;
2. isotropic remeshing at the target length;
3. collapse rim edges shorter than ``RIM_MERGE_FRACTION`` of the target (after
   step 2 only rim edges are that short: interior ones are >= 4/5 of it) to
   their midpoints, along the rim; merging all vertices that close would also
   fuse two rims that pass near each other (non-manifold);
4. isotropic remeshing again, to even out the triangles next to the merged rim;
5. every node moved to its closest point on the patch itself (libigl's AABB tree).

``targetlen`` is not the mean edge length MeshLab produces, so the target is
corrected by the measured ratio (at most ``TARGET_CORRECTIONS`` times) until
the mean edge length is within 2 % of the spacing. A result with a closed hole
(a triangle whose inradius is at most the bar radius, usually a sliver at a rim)
is remeshed at ``SLIVER_FACTORS`` times that target too, and the best is kept.

Mending. On real scans the remesher now and then leaves a lattice wound
inconsistently or with a non-manifold vertex (two rim arcs through one node).
Such a result is mended with MeshLab's filters (faces re-oriented coherently,
non-manifold edges and vertices repaired) and checked again (consistent
winding, rims simple loops, one piece); when that is not enough the remesh is
retried at targets ``RETRY_FACTORS`` times the current one, and only then is it
an error, naming what the user can change.
"""

from __future__ import annotations

import igl
import numpy as np
import pymeshlab
import trimesh
from scipy.spatial import cKDTree

from ..errors import StageError
from ..lattice.lattice import Lattice, Surface, unique_edges
from ..lattice.measure import triangle_geometry, triangle_quality

REMESH_ITERATIONS = 8
TARGET_CORRECTIONS = 3
RIM_MERGE_FRACTION = 0.6
RETRY_FACTORS = (1.03, 0.97, 1.06, 0.94)
#: Targets (x the corrected one) tried when a draft has a closed hole: slivers move with small changes.
SLIVER_FACTORS = (0.99, 1.01, 0.98, 1.02)
COARSE_FACTOR = 8


def remesh(patch: trimesh.Trimesh, spacing_mm: float, bar_radius_mm: float,
           iterations: int = REMESH_ITERATIONS) -> Lattice:
    """A lattice on ``patch`` with mean edge length close to ``spacing_mm``.

    The patch itself becomes the lattice's ``surface`` (what later stages keep
    the nodes on). Deterministic: neither decimation nor MeshLab's remesher uses
    randomness.
    """
    pv, pf = np.asarray(patch.vertices, float), np.asarray(patch.faces, np.int64)
    coarse = _coarse(pv, pf, float(patch.area), spacing_mm)
    surface = Surface(pv, pf)

    def at(target: float) -> tuple[Lattice, float]:
        vertices, faces, target = _isotropic_mended(coarse, patch, target, iterations, spacing_mm)
        # MeshLab reprojects onto its decimated working copy; put the nodes back
        # on the patch itself (moves of up to ~2 mm, mean ~0.2 mm).
        vertices = surface.closest(vertices)[2]
        return Lattice(vertices, faces, bar_radius_mm, surface), target

    target = spacing_mm
    for _ in range(TARGET_CORRECTIONS + 1):
        lattice, target = at(target)
        ratio = spacing_mm / lattice.edge_lengths.mean()
        if abs(ratio - 1) < 0.02:
            break
        target *= ratio
    # A draft with a closed hole (a sliver at a rim, bars of bar_radius_mm fill it) is remeshed at the
    # nearby targets too and the best kept (fewest closed holes, then the best q_min): the optimiser
    # keeps no state with a lower q_min than its input, so it cannot always trade a sliver away.
    best = (_closed_holes(lattice), -float(triangle_quality(lattice.vertices, lattice.faces).min()))
    for factor in SLIVER_FACTORS if best[0] else ():
        trial, _ = at(target * factor)
        found = (_closed_holes(trial), -float(triangle_quality(trial.vertices, trial.faces).min()))
        if found < best:
            lattice, best = trial, found
        if best[0] == 0:
            break
    return lattice


def _closed_holes(lattice: Lattice) -> int:
    """Triangles whose inradius is at most the bar radius (bars leave no hole)."""
    return int(np.count_nonzero(triangle_geometry(lattice.vertices, lattice.faces)[1] <= lattice.bar_radius_mm))


def _coarse(vertices: np.ndarray, faces: np.ndarray, area: float, spacing_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The patch decimated to about the face count of equilateral triangles of side ``spacing_mm``."""
    count = max(int(area / (np.sqrt(3) / 4 * spacing_mm**2)), 8)
    if len(faces) > COARSE_FACTOR * count:
        try:
            v, f, _, _ = igl.decimate(np.asfortranarray(vertices), np.asfortranarray(faces, np.int32),
                                      COARSE_FACTOR * count)
            vertices, faces = np.asarray(v, float), np.asarray(f, np.int64)
        except (ValueError, RuntimeError):
            pass  # libigl wants a manifold patch; MeshLab decimates the rest
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertices, np.asarray(faces, np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=count, preserveboundary=False, preservenormal=True, preservetopology=True,
        optimalplacement=False, planarquadric=True, qualitythr=0.5)
    out = ms.current_mesh()
    return out.vertex_matrix(), out.face_matrix()


def _isotropic(coarse: tuple[np.ndarray, np.ndarray], patch: trimesh.Trimesh, target_mm: float,
               iterations: int) -> tuple[np.ndarray, np.ndarray]:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(coarse[0], coarse[1]))
    remesh_args = dict(
        iterations=iterations, adaptive=False, targetlen=pymeshlab.PureValue(target_mm),
        featuredeg=180.0,  # a skin patch has no creases to keep: the rims are its only features
        checksurfdist=False, splitflag=True, collapseflag=True, swapflag=True, smoothflag=True,
        reprojectflag=True)
    ms.meshing_isotropic_explicit_remeshing(**remesh_args)
    out = ms.current_mesh()
    vertices, faces = _collapse_short_rim_edges(out.vertex_matrix(), out.face_matrix(),
                                                RIM_MERGE_FRACTION * target_mm)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertices, faces.astype(np.int32)))
    ms.meshing_isotropic_explicit_remeshing(**remesh_args)
    return _mend(ms, patch)


def _collapse_short_rim_edges(vertices: np.ndarray, faces: np.ndarray, threshold_mm: float,
                              passes: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Rim edges shorter than ``threshold_mm`` collapsed to their midpoints.

    Each pass collapses the short rim edges that are the shortest short rim edge
    at both their ends (a matching: no two share a vertex), so a run of short
    edges shortens edge by edge instead of shrinking to one point.
    """
    vertices = np.asarray(vertices, float)
    faces = np.asarray(faces, np.int64)
    for _ in range(passes):
        edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        unique, counts = unique_edges(edges, return_counts=True)
        rim = unique[counts == 1]
        length = np.linalg.norm(vertices[rim[:, 1]] - vertices[rim[:, 0]], axis=1)
        rim, length = rim[length < threshold_mm], length[length < threshold_mm]
        if len(rim) == 0:
            break
        shortest = np.full(len(vertices), np.inf)
        np.minimum.at(shortest, rim[:, 0], length)
        np.minimum.at(shortest, rim[:, 1], length)
        pick = rim[(length == shortest[rim[:, 0]]) & (length == shortest[rim[:, 1]])]
        # Ties (two equal shortest edges at one vertex): one edge per vertex.
        keep = np.ones(len(pick), bool)
        for col in (0, 1):
            _, idx = np.unique(pick[:, col], return_index=True)
            mask = np.zeros(len(pick), bool)
            mask[idx] = True
            keep &= mask
        pick = pick[keep]
        pick = pick[~np.isin(pick[:, 0], pick[:, 1])]
        target = np.arange(len(vertices))
        target[pick[:, 1]] = pick[:, 0]
        vertices = vertices.copy()
        vertices[pick[:, 0]] = 0.5 * (vertices[pick[:, 0]] + vertices[pick[:, 1]])
        faces = target[faces]
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])]
    used, inverse = np.unique(faces, return_inverse=True)
    return vertices[used], inverse.reshape(-1, 3)


def _problem(vertices: np.ndarray, faces: np.ndarray) -> str:
    """What is wrong with a remeshed lattice, or "" when nothing."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if len(faces) == 0:
        return "no triangles"
    if not mesh.is_winding_consistent:
        return "an inconsistently wound lattice"
    try:
        Lattice(vertices, faces).boundary_loops
    except ValueError:
        return "a non-manifold rim vertex"
    pieces = trimesh.graph.connected_components(mesh.face_adjacency, nodes=np.arange(len(faces)), min_len=1)
    if len(pieces) != 1:
        return "a lattice in several pieces"
    return ""


def _mend(ms: pymeshlab.MeshSet, patch: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """The remesher's result, re-oriented and with non-manifold elements repaired if needed."""
    out = ms.current_mesh()
    vertices, faces = out.vertex_matrix(), out.face_matrix()
    if _problem(vertices, faces):
        ms.meshing_repair_non_manifold_edges(method="Remove Faces")
        ms.meshing_repair_non_manifold_vertices()
        ms.meshing_re_orient_faces_coherently()
        ms.meshing_remove_unreferenced_vertices()
        out = ms.current_mesh()
        vertices, faces = out.vertex_matrix(), out.face_matrix()
        # Re-orienting may have turned the whole lattice over: wind it like the patch.
        normals = trimesh.Trimesh(vertices, faces, process=False).face_normals
        _, nearest = cKDTree(patch.triangles_center).query(vertices[faces].mean(axis=1))
        if np.einsum("ij,ij->", normals, patch.face_normals[nearest]) < 0:
            faces = faces[:, ::-1]
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.remove_unreferenced_vertices()
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _isotropic_mended(coarse: tuple[np.ndarray, np.ndarray], patch: trimesh.Trimesh, target_mm: float,
                      iterations: int, spacing_mm: float) -> tuple[np.ndarray, np.ndarray, float]:
    """``_isotropic`` at ``target_mm``, retried at nearby targets until the lattice is sound."""
    problem = ""
    for factor in (1.0, *RETRY_FACTORS):
        vertices, faces = _isotropic(coarse, patch, target_mm * factor, iterations)
        problem = _problem(vertices, faces)
        if not problem:
            return vertices, faces, target_mm * factor
    raise StageError(f"remeshing the trimmed patch at {spacing_mm:g} mm spacing left {problem} at every "
                     f"target tried ({target_mm:.2f} mm x {', '.join(map(str, (1.0, *RETRY_FACTORS)))}); "
                     f"try another --spacing (e.g. {0.9 * spacing_mm:.0f} or {1.1 * spacing_mm:.0f}) or move "
                     f"the trim planes (--trim-distal/--trim-proximal)")
