"""Moving a finished splint to the scan file's frame keeps its checked meshes (no second tessellation)."""

from __future__ import annotations

import numpy as np
import pytest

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


def test_moved_splint_moves_its_holders_placements_and_plane(cached_build):
    """A build from a scan far from the origin hands out the splint moved to the file's frame: its
    holders, placements and plane go with the parts, so they can be shown and measured together."""
    splint = cached_build("example").splint
    offset = np.array([2500.0, -1200.0, 800.0])
    moved = splint.moved(offset)
    boxes = [p.bounding_box(optimal=False) for p in moved.parts]
    lo = np.min([tuple(b.min) for b in boxes], axis=0)
    hi = np.max([tuple(b.max) for b in boxes], axis=0)
    assert len(moved.holders) == len(splint.holders) > 0
    for h, h0 in zip(moved.holders, splint.holders):
        box = h.part.bounding_box()  # fused into the parts: inside their box
        assert np.all(np.array(tuple(box.min)) >= lo - 1e-6) and np.all(np.array(tuple(box.max)) <= hi + 1e-6)
        np.testing.assert_allclose(tuple(h.location.position), np.array(tuple(h0.location.position)) + offset,
                                   atol=1e-9)
        np.testing.assert_allclose(tuple(box.min), np.array(tuple(h0.part.bounding_box().min)) + offset, atol=1e-6)
        assert h.part.label == h0.part.label and str(h.part.color) == str(h0.part.color)
        assert h.part.volume == pytest.approx(h0.part.volume, rel=1e-12)
        assert h.frame == h0.frame and h.template is h0.template
        for (o, d), (o0, d0) in zip(h.hole_axes, h0.hole_axes):
            np.testing.assert_allclose(o, np.array(o0) + offset, atol=1e-9)
            assert d == d0
        if h0.cutter is not None:
            np.testing.assert_allclose(tuple(h.cutter.bounding_box().min),
                                       np.array(tuple(h0.cutter.bounding_box().min)) + offset, atol=1e-6)
    for p, p0 in zip(moved.placements, splint.placements):
        np.testing.assert_allclose(p.origin, p0.origin + offset, atol=1e-9)
        assert p.name == p0.name and p.t_mm == p0.t_mm
    np.testing.assert_allclose(moved.plane.point, splint.plane.point + offset, atol=1e-9)
    np.testing.assert_array_equal(moved.plane.normal, splint.plane.normal)
    # Each moved holder's hole still lies in the moved split plane, as before the move.
    for h, h0 in zip(moved.holders, splint.holders):
        for (o, _), (o0, _) in zip(h.hole_axes, h0.hole_axes):
            assert moved.plane.signed_distance(np.array(o)) == pytest.approx(
                splint.plane.signed_distance(np.array(o0)), abs=1e-6)
    assert moved.report == splint.report
