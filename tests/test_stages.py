"""Stages 2-4 (offset, trim, remesh) on the built-in example and the real wrist scan."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from splintcad.errors import StageError
from splintcad.lattice.lattice import read_lattice
from splintcad.lattice.measure import measure
from splintcad.mesh.trim import _may_have_small_holes, _pieces, region_planes, trim
from splintcad.params import DesignParams

# Distance-field offset: stated tolerance on |distance to skin - offset|.
OFFSET_TOLERANCE_MM = 0.5


@pytest.fixture(params=["example", "wrist"])
def draft_state(request):
    name = "example_draft_state" if request.param == "example" else "wrist_draft_state"
    return request.getfixturevalue(name)


@pytest.fixture(params=["example", "wrist"])
def sleeve_state(request):
    """A sleeve patch: the example (no hand: auto chooses a sleeve) and the wrist forced to one."""
    if request.param == "example":
        return request.getfixturevalue("example_draft_state")
    state, report = request.getfixturevalue("wrist_sleeve_state")
    return state, {"stages": {"trim": report.as_dict()}}


def _sample(points: np.ndarray, n: int = 4000) -> np.ndarray:
    rng = np.random.default_rng(1)
    return points[rng.choice(len(points), min(n, len(points)), replace=False)]


def test_offset_is_at_bar_radius_within_tolerance(draft_state):
    state, report = draft_state
    off = state.offset
    assert off.is_watertight and off.volume > 0
    # It wraps the skin between the region's planes (cropped a margin beyond them, so not all of it).
    skin = np.asarray(state.scan.vertices)
    for plane in region_planes(state.region, state.axis):
        skin = skin[(skin - plane.point) @ plane.normal >= 0]
    assert off.contains(_sample(skin, 500)).all()
    # Independent check on random surface points, not just the mesh vertices, in the region's
    # planes (the skin is cropped a margin beyond them, so the offset is exact there).
    points, _ = trimesh.sample.sample_surface(off, 8000, seed=2)
    for plane in region_planes(state.region, state.axis):
        points = points[(points - plane.point) @ plane.normal >= 0]
    assert len(points) > 2000
    _, dist, _ = trimesh.proximity.closest_point(state.scan, points)
    assert np.abs(dist - state.params.offset_mm).max() < OFFSET_TOLERANCE_MM
    facts = report["stages"]["offset"]
    assert facts["face_deviation_max_mm"] < OFFSET_TOLERANCE_MM
    assert facts["self_intersecting_faces"] == 0


def test_offset_has_no_self_intersections_in_concave_places(wrist_draft_state):
    """The web between thumb and palm: vertex-normal offsets fold here, a distance field does not."""
    from splintcad.mesh.offset import _self_intersections

    state, _ = wrist_draft_state
    assert _self_intersections(state.offset) == 0


def test_patch_is_one_open_tube_with_two_rims(sleeve_state):
    state, _ = sleeve_state
    lattice = state.draft
    assert len(state.patch.split(only_watertight=False)) == 1
    assert len(lattice.boundary_loops) == 2
    # The two rims are the two ends of the tube: far apart along the axis.
    t = [state.axis.coordinates(lattice.vertices[loop])[:, 0].mean() for loop in lattice.boundary_loops]
    assert abs(t[0] - t[1]) > 80


def test_wrist_sleeve_covers_the_papers_stretch_but_no_thumb(wrist_sleeve_state, wrist_draft_path):
    state, _ = wrist_sleeve_state
    axis = state.axis
    paper = read_lattice(wrist_draft_path)
    t_ours = axis.coordinates(state.patch.vertices)[:, 0]
    rims = [axis.coordinates(paper.vertices[loop])[:, 0] for loop in paper.boundary_loops]
    ends = sorted(rims[:2], key=np.mean)  # the two tube ends; rims[2] is the paper's thumb hole
    thumb_hole = rims[2]
    # Same proximal end as the paper's draft (within a strut)...
    assert abs(t_ours.max() - ends[1].mean()) < 13
    # ...and distally we stop where the paper's thumb hole begins, not further.
    assert t_ours.min() >= thumb_hole.max() - 2
    assert t_ours.min() <= thumb_hole.max() + 15
    assert np.ptp(t_ours) > 0.5 * (ends[1].mean() - ends[0].mean())
    # No thumb: the paper's thumb-hole rim stays clear of our patch...
    _, d, _ = trimesh.proximity.closest_point(state.patch, paper.vertices[paper.boundary_loops[2]])
    assert d.min() > 5
    # ...and every cross-section of the patch is one limb, no wider than the hand detector allows.
    prof = state.profile
    inside = (prof.t > t_ours.min()) & (prof.t < t_ours.max())
    assert (prof.loops[inside] == 1).all()


def test_mean_edge_length_within_10_percent_of_spacing(draft_state):
    state, _ = draft_state
    m = measure(state.draft)
    assert abs(m.edge_length_mean_mm - state.params.spacing_mm) < 0.1 * state.params.spacing_mm
    assert m.surface_distance_max_mm < 0.05  # remeshing reprojects onto the patch


def test_other_spacing(example_draft_state):
    from splintcad.mesh.remesh import remesh

    state, _ = example_draft_state
    lattice = remesh(state.patch, 10.0, 2.0)
    assert abs(lattice.edge_lengths.mean() - 10.0) < 1.0


def test_user_plane_cuts_and_bad_planes_raise(example_draft_state):
    state, _ = example_draft_state
    axis = state.axis
    mid = axis.point(axis.t_distal + 0.5 * axis.length_mm)
    slanted = (tuple(mid), tuple(axis.direction + 0.3 * axis.u))
    patch, rep = trim(state.offset, axis, state.profile, DesignParams(planes=(slanted,)))
    assert rep.boundary_loops == 2 and patch.area < 0.75 * state.patch.area
    # Everything on the far side of a plane facing away from the limb: nothing left.
    away = (tuple(axis.point(axis.t_distal - 50)), tuple(-axis.direction))
    with pytest.raises(StageError, match="nothing"):
        trim(state.offset, axis, state.profile, DesignParams(planes=(away,)))
    # A lengthwise plane through the axis leaves half a tube, which wraps nothing.
    half = (tuple(axis.origin), tuple(axis.u))
    with pytest.raises(StageError, match="wraps around"):
        trim(state.offset, axis, state.profile, DesignParams(planes=(half,)))


def test_same_input_same_draft(wrist_draft_state):
    from splintcad.params import DesignParams
    from splintcad.pipeline import draft_lattice

    state, _ = wrist_draft_state
    again = draft_lattice(state.source, DesignParams())
    assert np.array_equal(again.vertices, state.draft.vertices)
    assert np.array_equal(again.faces, state.draft.faces)


def test_the_trims_pieces_are_trimeshs_split_with_small_holes_filled():
    """The trim's split skips trimesh's hole fill only where it adds nothing: pieces with a
    triangle hole, a quad hole, a rim pinched at a vertex, and plain long rims come out as
    ``split(only_watertight=False)`` gives them, face for face."""
    tube = trimesh.creation.cylinder(radius=20.0, height=60.0, sections=48)
    tube = trimesh.Trimesh(tube.vertices, tube.faces[np.abs(tube.triangles_center[:, 2]) < 29.0], process=True)
    tube = tube.subdivide().subdivide()
    holed = tube.copy()
    holed.update_faces(np.arange(len(holed.faces)) != np.argmin(np.abs(holed.triangles_center[:, 2])))  # a hole
    ring = trimesh.creation.annulus(r_min=5.0, r_max=9.0, height=1.0).apply_translation([80.0, 0, 0])
    ball = trimesh.creation.icosphere(2, 5.0).apply_translation([0.0, 80.0, 0])
    pair = ball.face_adjacency[0]
    quad = trimesh.Trimesh(ball.vertices, np.delete(ball.faces, pair, axis=0), process=True)  # a quad hole
    for mesh in (tube, holed, trimesh.util.concatenate([tube, ring, quad]), quad, ball):
        expected = mesh.copy().split(only_watertight=False)
        got = _pieces(mesh.copy())
        assert len(got) == len(expected)
        for a, b in zip(got, expected):
            np.testing.assert_array_equal(a.faces, b.faces)
            np.testing.assert_array_equal(a.vertices, b.vertices)
    assert not _may_have_small_holes(trimesh.util.concatenate([ball, tube]))  # long rims (not the first vertices)
    assert _may_have_small_holes(holed) and _may_have_small_holes(quad)
    assert len(_pieces(holed.copy())[0].faces) == len(holed.faces) + 1  # the holes filled
    assert len(_pieces(quad.copy())[0].faces) == len(quad.faces) + 2
