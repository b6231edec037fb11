"""splintcad.mesh.remesh: rim collapse that keeps near rims apart, mending, the error when nothing works."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from splintcad.errors import StageError
from splintcad.lattice.lattice import Lattice
from splintcad.mesh import remesh as rm


def _annulus(r_in: float, r_out: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A flat ring strip: n vertices on each circle, 2n triangles, outward (+z) wound."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    inner = np.column_stack([r_in * np.cos(t), r_in * np.sin(t), np.zeros(n)])
    outer = np.column_stack([r_out * np.cos(t), r_out * np.sin(t), np.zeros(n)])
    i = np.arange(n)
    j = (i + 1) % n
    faces = np.vstack([np.column_stack([i, n + i, n + j]), np.column_stack([i, n + j, j])])
    return np.vstack([inner, outer]), faces


def test_short_rim_edges_collapse_along_their_rim_only():
    """Two rims 6 mm apart with 3-4 mm edges: collapsing edges under 5 mm must not fuse the rims
    (merging every vertex pair that close did, leaving non-manifold edges)."""
    vertices, faces = _annulus(30.0, 36.0, 60)
    v, f = rm._collapse_short_rim_edges(vertices, faces, 5.0)
    mesh = trimesh.Trimesh(v, f, process=False)
    edges = np.sort(mesh.edges, axis=1)
    assert np.unique(edges, axis=0, return_counts=True)[1].max() <= 2  # still manifold
    loops = Lattice(v, f).boundary_loops
    assert len(loops) == 2
    radii = sorted(np.linalg.norm(v[loop[0], :2]) for loop in loops)
    assert radii[0] == pytest.approx(30.0, abs=0.3) and radii[1] == pytest.approx(36.0, abs=0.3)
    # Every rim edge is now at least 5 mm, or was merged no further than a pair at a time.
    rim_len = [np.linalg.norm(v[np.roll(loop, -1)] - v[loop], axis=1) for loop in loops]
    assert min(length.min() for length in rim_len) >= 4.0
    assert min(len(loop) for loop in loops) >= 20  # a run of short edges did not shrink to a point


def test_a_flipped_face_is_mended(example_draft_state):
    import pymeshlab

    state, _ = example_draft_state
    lattice = state.draft
    faces = lattice.faces.copy()
    faces[5] = faces[5, ::-1]
    assert rm._problem(lattice.vertices, faces) == "an inconsistently wound lattice"
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(lattice.vertices, faces.astype(np.int32)))
    v, f = rm._mend(ms, state.patch)
    assert rm._problem(v, f) == ""
    # Wound like the patch (outward), the same triangles.
    assert np.allclose(trimesh.Trimesh(v, f, process=False).area, trimesh.Trimesh(lattice.vertices, lattice.faces).area)
    assert trimesh.Trimesh(v, f, process=False).face_normals[5] @ trimesh.Trimesh(
        lattice.vertices, lattice.faces).face_normals[5] > 0.99


def test_when_no_target_mends_it_the_error_says_what_to_change(example_draft_state, monkeypatch):
    state, _ = example_draft_state
    vertices, faces = state.draft.vertices, state.draft.faces
    two = (np.vstack([vertices, vertices + [0, 0, 500.0]]), np.vstack([faces, faces + len(vertices)]))
    calls = []

    def broken(coarse, patch, target, iterations):
        calls.append(target)
        return two

    monkeypatch.setattr(rm, "_isotropic", broken)
    with pytest.raises(StageError, match=r"a lattice in several pieces.*--spacing.*--trim-distal"):
        rm.remesh(state.patch, 13.0, 2.0)
    assert len(calls) == 1 + len(rm.RETRY_FACTORS)  # every retry target was tried


def test_remesh_is_deterministic(example_draft_state):
    state, _ = example_draft_state
    a = rm.remesh(state.patch, 13.0, 2.0)
    np.testing.assert_array_equal(a.vertices, state.draft.vertices)
    np.testing.assert_array_equal(a.faces, state.draft.faces)
