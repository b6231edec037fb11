"""The offset's fold smoothing gives the same answer whatever MeshLab ran before in the process.

MeshLab's self-intersection test checks each pair of faces in one order only
while a per-face flag bit is free, and a few calls of other filters (close
holes, re-orient coherently, topological measures) leave those bits taken; the
pair test is not symmetric for coplanar faces that touch, so the foot scan
kiri_1 got a different offset (and lattice) after another build in the same
process. The check runs in a fresh interpreter: the test process itself has
usually run those filters already.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pymeshlab
import trimesh

from splintcad.mesh.offset import _Reach, _retest, _unfold, self_intersecting_faces

# Two coplanar triangles (plane z = 0.3 x + 0.7 y) touching where the second's
# first corner lies on the first's edge: MeshLab's pair test finds them
# intersecting in one order of the pair and not in the other.
_TOUCHING = """
import json, sys
import numpy as np, pymeshlab, trimesh
from splintcad.mesh.offset import self_intersecting_faces
p = np.array([[0.26161213, 0.29849114], [0.81422574, 0.09191594], [0.60010053, 0.72856053],
              [0.0, 0.0], [0.27496937, 0.65743301], [0.56226566, 0.15006226]])
s = 0.6
p[3] = s * p[0] + (1 - s) * p[1]
v = np.column_stack([p[:, 0], p[:, 1], 0.3 * p[:, 0] + 0.7 * p[:, 1]])
f = np.array([[0, 1, 2], [3, 4, 5]])
out = [self_intersecting_faces(v, f).tolist(), self_intersecting_faces(v, f[::-1])[::-1].tolist()]
cube = trimesh.creation.box()
for _ in range(6):  # each call leaves a flag bit taken
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(cube.vertices, cube.faces))
    ms.meshing_close_holes()
out += [self_intersecting_faces(v, f).tolist(), self_intersecting_faces(v, f[::-1])[::-1].tolist()]
json.dump(out, sys.stdout)
"""


def test_self_intersections_do_not_depend_on_former_meshlab_filters():
    proc = subprocess.run([sys.executable, "-c", _TOUCHING], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    answers = json.loads(proc.stdout)
    # Fresh and after the filters, either face order: the pair tested both ways.
    assert answers == [[True, True]] * 4, answers


def test_fold_smoothing_near_the_folds_is_the_whole_mesh_answer():
    """The fold smoothing's re-test of the faces near moved vertices equals testing every face, and its
    smoothing of the folds' neighbourhood equals MeshLab's on the whole mesh."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    rng = np.random.default_rng(3)
    v = np.asarray(sphere.vertices, float) * 10.0
    f = np.asarray(sphere.faces, np.int64)
    folded = v.copy()
    pushed = rng.choice(len(v), 12, replace=False)
    across = np.array([sphere.vertex_neighbors[i][0] for i in pushed])
    folded[pushed] += 1.6 * (v[across] - v[pushed])  # each past a neighbour: folds
    hit = self_intersecting_faces(folded, f)
    folds = int(hit.sum())
    assert folds > 0
    moved = folded.copy()
    moved[pushed[:6]] = v[pushed[:6]]  # half of the folds undone
    again = _retest(folded, moved, hit, _Reach(folded, f))
    np.testing.assert_array_equal(again, self_intersecting_faces(moved, f))
    assert 0 < again.sum() < hit.sum()
    # Smoothing the folds' neighbourhood only gives the whole mesh's smoothing, to the bit.
    smoothed, left = _unfold(folded, f)
    reference = folded.copy()
    for _ in range(10):
        hit = self_intersecting_faces(reference, f)
        if not hit.any():
            break
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(reference, f.astype(np.int32), f_scalar_array=hit.astype(float)))
        ms.compute_selection_by_condition_per_face(condselect="fq > 0.5")
        ms.apply_selection_dilatation()
        ms.apply_coord_laplacian_smoothing(stepsmoothnum=2, selected=True)
        reference = ms.current_mesh().vertex_matrix()
    np.testing.assert_array_equal(smoothed, reference)
    assert left == self_intersecting_faces(reference, f).sum() < folds
