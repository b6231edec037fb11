"""The rim band: per-edge radii, holes measured with them, rim nodes lifted to clear the skin."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from scipy.spatial import cKDTree

from splintcad.lattice.lattice import Lattice
from splintcad.lattice.measure import measure
from splintcad.lattice.rim import closed_holes, rim_band
from splintcad.mesh.trim import thumb_field, thumb_gap_mm
from splintcad.synthetic import cylinder_lattice


def test_rim_bars_are_thicker_and_lifted():
    lattice = cylinder_lattice(nu=6, nv=5)
    band = rim_band(lattice, rim_radius_mm=2.5, node_radius_factor=1.25)
    edges = lattice.edges
    on_rim = np.isin(edges, lattice.boundary_vertices).all(axis=1)
    rim_edges = {tuple(sorted(e)) for e in lattice.boundary_edges}
    expected = np.array([2.5 if tuple(e) in rim_edges else 2.0 for e in edges])
    assert np.array_equal(band.bar_radii, expected) and on_rim[expected == 2.5].all()
    # Nodes: 1.25 x their thickest bar.
    assert np.allclose(band.node_radii[lattice.boundary_vertices], 1.25 * 2.5)
    inner = np.setdiff1d(np.arange(len(lattice.vertices)), lattice.boundary_vertices)
    assert np.allclose(band.node_radii[inner], 1.25 * 2.0)
    # Rim nodes lifted 0.5 mm off the surface (here the lattice's own triangles), inner ones stay.
    moved = np.linalg.norm(band.lattice.vertices - lattice.vertices, axis=1)
    assert np.allclose(moved[lattice.boundary_vertices], 0.5) and np.allclose(moved[inner], 0.0)
    assert band.facts["rim_bars"] == len(lattice.boundary_edges)


def test_closed_holes_with_per_edge_radii():
    lattice = cylinder_lattice(nu=6, nv=5)
    # Equal radii: the same count as the lattice measures.
    for r in (2.0, 3.5, 4.0):
        assert closed_holes(lattice, np.full(len(lattice.edges), r)) == measure(lattice, r).closed_holes
    # Thicker bars close more holes, never fewer.
    thin = closed_holes(lattice, np.full(len(lattice.edges), 3.0))
    mixed = closed_holes(lattice, np.where(np.arange(len(lattice.edges)) % 2 == 0, 3.0, 4.5))
    assert mixed >= thin


def test_rim_bars_never_close_a_hole():
    # 8 mm triangles: open with 2 mm bars (inradius 2.3 mm), closed where a rim bar is 3 mm thick.
    lattice = cylinder_lattice(nu=6, nv=5, spacing_mm=8.0)
    assert closed_holes(lattice, np.full(len(lattice.edges), 2.0)) == 0
    on_rim = np.isin(lattice.edges, lattice.boundary_vertices).all(axis=1)
    naive = closed_holes(lattice, np.where(on_rim, 3.0, 2.0))
    assert naive > 0
    band = rim_band(lattice, rim_radius_mm=3.0, node_radius_factor=1.25)
    assert band.facts["closed_holes_with_rim_bars"] == 0 == closed_holes(band.lattice, band.bar_radii)
    assert band.facts["rim_bars_thinned"] > 0
    assert (band.bar_radii >= 2.0).all()
    # Thinned only where needed: 13 mm triangles keep their 3 mm rim bars.
    wide = rim_band(cylinder_lattice(nu=6, nv=5), rim_radius_mm=3.0, node_radius_factor=1.25)
    assert wide.facts["rim_bars_thinned"] == 0 and (wide.bar_radii[wide.bar_radii > 2.0] == 3.0).all()


def test_unoptimised_drafts_keep_every_hole_open_with_rim_bars(example_draft_state, wrist_draft_state):
    """optimizer = "off": the remesher's draft goes to the rim band as it is; its rim bars close nothing."""
    from splintcad.params import DesignParams

    p = DesignParams()
    for state, _ in (example_draft_state, wrist_draft_state):
        band = rim_band(state.draft, p.rim_bar_radius, p.node_radius_factor, p.node_radius_mm)
        assert band.facts["closed_holes_with_rim_bars"] == 0 == closed_holes(band.lattice, band.bar_radii)


def test_thumb_gap_and_field_equal_the_full_nearest_point_search():
    """The thumb's gap and cut field search the thumb's skin only as far as can matter: the same
    values as the nearest point among all of it, near the thumb and (the gap's fallback) far away."""
    rng = np.random.default_rng(4)
    skin = rng.normal(0.0, 6.0, (2000, 3)) * [1.0, 1.0, 3.0]
    plan = SimpleNamespace(thumb_skin=skin, thumb_skin_mm=5.0, thumb_tube_mm=12.0,
                           thumb_segment=(np.array([0.0, 0.0, -20.0]), np.array([0.0, 0.0, 20.0])))
    tree = cKDTree(skin)
    for shift in (15.0, 120.0):  # bars beside the thumb, and all beyond the first search
        v = rng.uniform(-30, 30, (60, 3)) + [shift, 0.0, 0.0]
        faces = np.array([[i, i + 1, i + 2] for i in range(0, 57, 3)])
        lattice = Lattice(v, faces)
        radii = np.full(len(lattice.edges), 2.0)
        a, b = v[lattice.edges[:, 0]], v[lattice.edges[:, 1]]
        n = int(np.ceil(np.linalg.norm(b - a, axis=1).max() / 0.5)) + 1
        s = np.linspace(0.0, 1.0, n)
        d, _ = tree.query((a[:, None] + s[None, :, None] * (b - a)[:, None]).reshape(-1, 3))
        assert thumb_gap_mm(lattice, radii, plan) == float((d.reshape(len(a), n).min(axis=1) - radii).min())
    points = rng.uniform(-60, 60, (3000, 3))
    axis_v = plan.thumb_segment[1] - plan.thumb_segment[0]
    t = np.clip((points - plan.thumb_segment[0]) @ axis_v / (axis_v @ axis_v), 0.0, 1.0)
    tube = np.linalg.norm(points - (plan.thumb_segment[0] + t[:, None] * axis_v), axis=1) - plan.thumb_tube_mm
    near = tube < plan.thumb_skin_mm + 20.0
    expected = tube.copy()
    expected[near] = np.minimum(tube[near], tree.query(points[near])[0] - plan.thumb_skin_mm)
    np.testing.assert_array_equal(thumb_field(points, plan), expected)
