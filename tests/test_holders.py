"""Holder placement: split plane, split lines, frames in the plane, conformal fit, skin distance, node lift."""

import numpy as np
import pytest
from splintcad.templates import place, screw_block
from tube_lattice import tube

from splintcad.errors import StageError
from splintcad.parts.holders import (
    UNDERSIDE_GAP_MM,
    axial_positions,
    bars_under,
    conform,
    fit_holder,
    part_skin_clearance,
    place_holders,
    split_lines,
    split_plane,
)
from splintcad.parts.skin import SkinDistance, lattice_clearance, lift_nodes


@pytest.fixture(scope="module")
def setup():
    lattice, axis, skin = tube()
    return lattice, axis, skin, screw_block(bar_radius_mm=2.0, node_radius_mm=2.5)


def test_split_plane_contains_the_axis():
    _, axis, _ = tube(nu=6, nv=2)
    p0 = split_plane(axis, 0)
    assert np.allclose(p0.normal, axis.v) and np.allclose(p0.lateral, axis.u)
    p90 = split_plane(axis, 90)
    assert np.allclose(p90.normal, -axis.u, atol=1e-12)
    for p in (p0, p90, split_plane(axis, 33)):
        assert abs(p.normal @ axis.direction) < 1e-12
        assert p.signed_distance(axis.point(np.array([0.0, 50.0]))) == pytest.approx([0, 0], abs=1e-9)


def test_two_split_lines_one_per_side(setup):
    lattice, axis, _, _ = setup
    plane = split_plane(axis, 0)
    a, b = split_lines(lattice.support.mesh, axis, plane)
    assert (a.side, b.side) == (1, -1)
    length = lattice.vertices[:, 2].max()
    for line, x in ((a, 25.0), (b, -25.0)):
        assert np.allclose(line.segments[..., 0], x, atol=1e-6)
        assert line.t_range == pytest.approx((0.0, length), abs=1e-6)


@pytest.mark.parametrize("angle", [0.0, 30.0])
def test_placement_frames_lie_in_the_split_plane(setup, angle):
    lattice, axis, _, h = setup
    plane = split_plane(axis, angle)
    length = h.x_extent_mm[1] - h.x_extent_mm[0]
    pl = place_holders(lattice, axis, plane, per_side=3, holder_length_mm=length)
    assert [p.side for p in pl] == [1, 1, 1, -1, -1, -1]
    for p in pl:
        assert abs(p.x_axis @ plane.normal) < 1e-9 and abs(p.z_axis @ plane.normal) < 1e-9
        assert abs(plane.signed_distance(p.origin)) < 1e-9
        assert lattice.support.distance([p.origin])[0] < 1e-6  # on the surface
        radial = p.origin - axis.point(p.t_mm)
        assert p.z_axis @ radial / np.linalg.norm(radial) > 0.99  # outward
        assert abs(np.cross(p.z_axis, p.x_axis) @ plane.normal) == pytest.approx(1.0)  # +Y = split normal
    t = np.array([p.t_mm for p in pl[:3]])
    assert np.allclose(np.diff(t), np.diff(t)[0])  # evenly spaced
    margin = 0.5 * (length + lattice.bar_radius_mm)  # the end walls cut through the rim bars
    assert t[0] == pytest.approx(margin) and t[-1] == pytest.approx(lattice.vertices[:, 2].max() - margin)


def test_axial_positions():
    assert axial_positions((0, 100), 1, 10) == pytest.approx([50])
    assert axial_positions((0, 100), 3, 10) == pytest.approx([10, 50, 90])
    with pytest.raises(StageError, match="shorter.*split_angle_deg.*holders_per_side"):
        axial_positions((0, 10), 2, 8)
    with pytest.raises(ValueError, match="holders_per_side"):
        axial_positions((0, 100), 0, 8)


def _fitted(setup, skin, per_side=2):
    """Each raw placement slid onto bars and conformed to ``skin`` (a SkinDistance)."""
    from splintcad.brep.bars import prepare_bars

    lattice, axis, _, h = setup
    plane = split_plane(axis, 0)
    bars = prepare_bars(lattice, 2.0, 2.5)
    lines = {ln.side: ln for ln in split_lines(lattice.support.mesh, axis, plane)}
    out = []
    for p in place_holders(lattice, axis, plane, per_side=per_side, holder_length_mm=12):
        q = fit_holder(p, h, lines[p.side], lattice.support.mesh, axis, plane, bars.nodes, bars.edges, 6.0,
                       per_side=per_side)
        part, facts = conform(place(h, q.origin, q.x_axis, q.z_axis), q, skin, 0.5)
        out.append((q, part, facts))
    return out


def test_conformal_holders_follow_the_skin_and_touch_bars(setup):
    """On the tube the underside follows the skin 0.5 mm off it: planar triangles in strips across the
    tube (straight along it), as few as keep within UNDERSIDE_GAP_MM of the offset surface."""
    lattice, axis, skin, h = setup
    sd = SkinDistance.of(skin)
    for q, part, facts in _fitted(setup, sd):
        assert q.bars_touched >= 1 and q.slide_mm == 0
        assert facts["underside"] == "mesh" and facts["underside_gap_mm"] <= UNDERSIDE_GAP_MM
        assert facts["measured_skin_clearance_mm"] == pytest.approx(0.5, abs=0.05)
        assert part_skin_clearance(part, sd) >= 0.45
        assert len(part.solids()) == 1 and part.is_valid
        # it reaches down below the template's own underside (-1 mm), to the bars' undersides
        assert facts["underside_min_z_mm"] < -1.3


def test_skin_distance_sign_and_direction():
    _, _, skin = tube(nu=6, nv=2)  # skin radius 23
    sd = SkinDistance.of(skin)
    pts = np.array([[24.0, 0, 10], [22.0, 0, 10], [0, 25.0, 12]])
    d, direction = sd.query(pts)
    assert d == pytest.approx([1.0, -1.0, 2.0], abs=0.02)
    assert direction[0] == pytest.approx([1, 0, 0], abs=0.02) and direction[2] == pytest.approx([0, 1, 0], abs=0.02)


def test_holder_on_a_skin_close_to_the_bars_still_clears_it(setup):
    _, _, fat_skin = tube(offset=1.2)  # skin 0.2 mm under the template's own underside
    sd = SkinDistance.of(fat_skin)
    for q, part, facts in _fitted(setup, sd, per_side=1):
        assert part_skin_clearance(part, sd) >= 0.4
        assert facts["underside_max_z_mm"] > -1.0  # cut above the template's own underside (-1 mm)


def test_split_line_without_bars_is_refused_saying_what_to_change(setup):
    from splintcad.brep.bars import prepare_bars

    lattice, axis, _, h = setup
    plane = split_plane(axis, 0)
    line = split_lines(lattice.support.mesh, axis, plane)[0]
    p = place_holders(lattice, axis, plane, per_side=1, holder_length_mm=12)[0]
    bars = prepare_bars(lattice, 2.0, 2.5)
    far = bars.nodes + 40 * np.array([0, 0, 1.0]) + np.array([0, 0, 1e3])  # every bar far away along the axis
    with pytest.raises(StageError, match="holders_per_side .* split_angle_deg"):
        fit_holder(p, h, line, lattice.support.mesh, axis, plane, far, bars.edges, 6.0, per_side=1)
    assert bars_under(p, h, bars.nodes, bars.edges) >= 1


def test_lift_nodes_clears_bars_and_spheres():
    """Straight bars between nodes on the offset cylinder cut chords towards the skin (sagitta
    L^2 / 8R) and 2.5 mm spheres reach 0.5 mm below 2 mm bars: lifting clears both."""
    lattice, _, skin = tube()
    sd = SkinDistance.of(skin)
    before = lattice_clearance(sd, lattice.vertices, lattice.edges, 2.0, 2.5)
    assert before["nodes"] == pytest.approx(-0.5, abs=0.01) and before["bars"] < -1.0
    nodes, lift = lift_nodes(lattice.vertices, lattice.edges, sd, 2.0, 2.5, 0.0)
    after = lattice_clearance(sd, nodes, lattice.edges, 2.0, 2.5, samples=33)
    assert min(after["bars"], after["nodes"]) >= -0.2 - 0.02
    assert lift.lifted_nodes == len(nodes) and lift.after_mm >= -0.2 - 1e-3


def test_mirrored_screw_block_is_the_other_countersink_side():
    """The -1 screw block of a build is the +1 one mirrored in y = 0 (not built again): the same solid
    and cutter as the template built with countersink_side=-1, with the same hole axis and radii."""
    from splintcad.parts.splint import mirrored
    from splintcad.parts.split import hole_radii

    built = screw_block(bar_radius_mm=2.0, node_radius_mm=2.5, countersink_side=-1)
    flip = mirrored(screw_block(bar_radius_mm=2.0, node_radius_mm=2.5, countersink_side=+1))
    assert flip.part.is_valid and len(flip.part.solids()) == 1 and flip.part.label == built.part.label
    for a, b in ((flip.part, built.part), (flip.cutter, built.cutter)):
        assert a.volume == pytest.approx(b.volume, rel=1e-12)
        assert sum(s.volume for s in a.cut(b).solids()) < 1e-9
        assert sum(s.volume for s in b.cut(a).solids()) < 1e-9
    assert np.allclose([np.r_[o, d] for o, d in flip.hole_axes], [np.r_[o, d] for o, d in built.hole_axes], atol=1e-12)
    assert hole_radii(flip) == hole_radii(built)
    assert flip.y_extent_mm == pytest.approx(built.y_extent_mm, abs=1e-9)
    assert (flip.x_extent_mm, flip.z_extent_mm, flip.hardware) == (built.x_extent_mm, built.z_extent_mm, built.hardware)


def test_the_underside_triangles_keep_within_the_gap_and_are_few_where_the_skin_is_simple():
    """A cylinder along x: strips (two node rows along the axis), within UNDERSIDE_GAP_MM above the
    heights and never below them; a bump adds rows and columns round it."""
    from splintcad.parts.holders import underside_mesh, underside_z

    gx, gy = np.meshgrid(np.linspace(-7, 7, 15), np.linspace(-9, 9, 19), indexing="ij")
    tube = np.sqrt(23.5 ** 2 - gy ** 2) - 23.5
    fit = underside_mesh(gx, gy, tube)
    assert len(fit["x"]) == 2 and 3 <= len(fit["y"]) <= 8
    z = underside_z(fit, gx, gy)
    assert np.all(z >= tube - 1e-12) and fit["gap_mm"] == pytest.approx(np.max(z - tube)) and fit["gap_mm"] <= UNDERSIDE_GAP_MM
    bump = tube + 1.5 * np.exp(-((gx - 2) ** 2 + (gy + 3) ** 2) / 4)
    fit = underside_mesh(gx, gy, bump)
    assert len(fit["x"]) > 2
    assert np.all(underside_z(fit, gx, gy) >= bump - 1e-12) and fit["gap_mm"] <= UNDERSIDE_GAP_MM
