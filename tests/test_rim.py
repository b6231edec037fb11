"""The rim band: per-edge radii, holes measured with them, rim nodes lifted to clear the skin."""

from __future__ import annotations

import numpy as np

from splintcad.lattice.measure import measure
from splintcad.lattice.rim import closed_holes, rim_band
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
