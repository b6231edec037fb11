"""Moving a finished splint to the scan file's frame keeps its checked meshes (no second tessellation)."""

from __future__ import annotations

import numpy as np

from splintcad.export import closed_surface


def test_moved_splint_keeps_its_meshes_moved(cached_build, monkeypatch):
    splint = cached_build("example").splint
    before = {p.label: splint.mesh(p.label) for p in splint.parts}  # made by the build
    offset = np.array([2500.0, -1200.0, 800.0])

    def no_meshing(*_a, **_k):
        raise AssertionError("a moved part was tessellated again")

    monkeypatch.setattr("splintcad.parts.splint.part_mesh", no_meshing)
    moved = splint.moved(offset)
    for p, q in zip(splint.parts, moved.parts):
        assert q.label == p.label
        np.testing.assert_allclose(np.array(tuple(q.location.position)),
                                   np.array(tuple(p.location.position)) + offset, atol=1e-9)
        m, m0 = moved.mesh(p.label), before[p.label]
        closed, pinched = closed_surface(m.faces)
        assert closed and pinched == 0
        assert len(m.faces) >= len(m0.faces) - 10  # at most a few slivers collapse at 2.5 m
        # Where the STL holds them: the same points, moved, to float32's resolution there.
        lo = m.vertices.min(axis=0)
        np.testing.assert_allclose(lo, m0.vertices.min(axis=0) + offset, atol=1e-3)
        assert m.chordal_deviation_mm == m0.chordal_deviation_mm


def test_a_mesh_float32_cannot_hold_there_is_made_again(cached_build):
    mesh = cached_build("example").splint.mesh("top")
    # 1e7 mm from the origin float32 steps by 1 mm on every axis: the 0.05 mm facets collapse.
    assert mesh.moved([1e7, 1e7, 1e7]) is None
    assert mesh.moved([0.0, 0.0, 0.0]) is not None
