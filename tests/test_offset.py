"""splintcad.mesh.offset on small synthetic skins: caps, pockets, the grid guard, the narrow band."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from splintcad.errors import StageError
from splintcad.mesh import offset as off
from splintcad.mesh.offset import close_rims, field_cell_size, offset_surface
from splintcad.mesh.scan import boundary_components


def _distance(skin: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    return trimesh.proximity.closest_point(skin, points)[1]


def _open_tube(radius: float, height: float, sections: int = 64, step_mm: float = 4.0) -> trimesh.Trimesh:
    """An open cylinder about z (centred at 0) of well-shaped triangles about ``step_mm`` tall (a cylinder's
    side subdivided to size is slivers a few hundredths of a mm wide, which cost the offset's sampling)."""
    rings = int(np.ceil(height / step_mm)) + 1
    a = np.linspace(0.0, 2 * np.pi, sections, endpoint=False)
    z = np.linspace(-height / 2, height / 2, rings)
    v = np.column_stack([np.tile(radius * np.cos(a), rings), np.tile(radius * np.sin(a), rings), np.repeat(z, sections)])
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(sections), indexing="ij")
    p0, p1 = i * sections + j, i * sections + (j + 1) % sections
    q0, q1 = p0 + sections, p1 + sections
    faces = np.concatenate([np.column_stack([p0.ravel(), p1.ravel(), q1.ravel()]),
                            np.column_stack([p0.ravel(), q1.ravel(), q0.ravel()])])
    return trimesh.Trimesh(v, faces, process=False)


def test_thick_solid_has_one_outer_sheet():
    """A ball far thicker than twice the offset: no inner sheet (its pocket is filled)."""
    ball = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
    mesh, report = offset_surface(ball, 2.0)
    assert mesh.is_watertight and len(mesh.split(only_watertight=False)) == 1
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert np.abs(r - 32.0).max() < 0.2  # the icosphere's facets are up to ~0.1 mm inside the sphere
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * 32.0**3, rel=0.01)
    assert report.open_rims == 0 and report.self_intersecting_faces == 0
    # Exact distances only in a band around the iso-surface, not on the whole grid.
    assert 0 < report.exact_points < 0.25 * report.field_cells


def test_open_tube_is_capped_and_offset_outside_only():
    """An open cylinder (two cut rims): the offset is one closed surface around the capped tube."""
    tube = _open_tube(30.0, 120.0)
    closed, rims, added = close_rims(tube)
    assert rims == 2 and added > 0 and closed.is_watertight
    mesh, report = offset_surface(tube, 2.0)
    assert mesh.is_watertight and len(mesh.split(only_watertight=False)) == 1
    assert report.open_rims == 2 and report.cap_faces == added
    side = np.abs(mesh.vertices[:, 2]) < 50  # away from the caps: 2 mm off the side wall
    assert np.abs(np.linalg.norm(mesh.vertices[side, :2], axis=1) - 32.0).max() < 0.1
    assert np.abs(mesh.vertices[:, 2]).max() == pytest.approx(62.0, abs=0.1)  # the caps, 2 mm out
    assert report.face_deviation_max_mm < 0.5


def test_rims_touching_at_a_vertex_are_closed():
    """Two holes sharing a vertex (no simple loops, MeshLab's hole filling refuses it): fans close them."""
    ball = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
    v = int(np.argmax(ball.vertices[:, 2]))
    ring = np.flatnonzero((ball.faces == v).any(axis=1))
    # Two faces of the fan around v sharing no edge: two triangular holes meeting at v.
    other = [f for f in ring[1:] if len(set(ball.faces[f]) & set(ball.faces[ring[0]])) == 1][0]
    keep = np.ones(len(ball.faces), bool)
    keep[[ring[0], other]] = False
    holed = trimesh.Trimesh(ball.vertices, ball.faces[keep], process=False)
    closed, rims, added = close_rims(holed)
    assert rims == 1 and added == 6  # one fan, its apex edge to v in four triangles: closed, not manifold
    assert len(boundary_components(closed)[0]) == 0
    mesh, _ = offset_surface(holed, 2.0)
    assert mesh.is_watertight
    assert np.abs(_distance(closed, mesh.vertices[:: max(1, len(mesh.vertices) // 2000)]) - 2.0).max() < 0.2


def test_a_grid_too_large_is_refused_before_building_it():
    with pytest.raises(StageError, match=r"crop the scan.*--units/--scale"):
        field_cell_size(np.array([[0, 0, 0], [5000.0, 3000.0, 3000.0]]), 2.0, 1.0)


def test_a_large_scan_gets_coarser_cells(monkeypatch):
    monkeypatch.setattr(off, "MAX_FIELD_CELLS", 1_000_000)
    cell, cells = field_cell_size(np.array([[0, 0, 0], [200.0, 100.0, 100.0]]), 2.0, 1.0)
    assert 1.0 < cell <= 2.0 and cells <= 1_000_000
    assert field_cell_size(np.array([[0, 0, 0], [50.0, 40.0, 30.0]]), 2.0, 1.0) == (1.0, 61 * 51 * 41)


def test_offset_is_deterministic_and_moves_with_the_skin():
    ball = trimesh.creation.icosphere(subdivisions=3, radius=25.0)
    a, _ = offset_surface(ball, 2.0)
    b, _ = offset_surface(ball, 2.0)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    moved = ball.copy()
    moved.apply_translation([123.25, -40.5, 7.0])
    c, _ = offset_surface(moved, 2.0)
    np.testing.assert_array_equal(a.faces, c.faces)
    np.testing.assert_allclose(c.vertices - [123.25, -40.5, 7.0], a.vertices, atol=1e-9)


def test_a_region_cropped_offset_is_the_whole_offset_between_its_planes():
    """A long tube offset for a region in its middle: the same surface between the planes, a smaller field."""
    from splintcad.params import Plane

    tube = _open_tube(25.0, 300.0)
    planes = (Plane((0, 0, -40.0), (0, 0, 1)), Plane((0, 0, 30.0), (0, 0, -1)))
    whole, whole_report = offset_surface(tube, 2.0)
    cropped, report = offset_surface(tube, 2.0, planes=planes)
    assert cropped.is_watertight and report.cropped_faces > 0 and report.open_rims == 2
    assert report.field_cells < 0.5 * whole_report.field_cells
    # Between the planes every point of the cropped offset is 2 mm from the whole tube ...
    between = np.abs(cropped.vertices[:, 2] - (-5.0)) <= 35.0
    assert np.abs(_distance(tube, cropped.vertices[between]) - 2.0).max() < 0.1
    # ... and the crop's own caps stay beyond the planes by more than the margin less the offset.
    z = cropped.vertices[:, 2]
    assert z.min() < -40.0 - off.CROP_MARGIN_MM and z.max() > 30.0 + off.CROP_MARGIN_MM
    assert np.abs(_distance(tube, cropped.vertices[(z > -40.0 - off.CROP_MARGIN_MM) & (z < 30 + off.CROP_MARGIN_MM)])
                  - 2.0).max() < 0.1


def _noisy_ball(radius: float = 30.0, noise_mm: float = 0.1) -> trimesh.Trimesh:
    """An icosphere with scanner-like noise on its vertices (grid distances that tie in many ways)."""
    ball = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    rng = np.random.default_rng(7)
    v = np.asarray(ball.vertices) * (1 + noise_mm / radius * rng.standard_normal((len(ball.vertices), 1)))
    return trimesh.Trimesh(v * [1.0, 0.8, 1.6], ball.faces, process=False)


@pytest.mark.parametrize("cell", [1.0, 0.9025])
def test_the_field_in_slabs_is_the_whole_grids_to_the_bit(cell):
    """The distance field computed in slabs side by side (threads) gives the one-piece field's
    marching-cubes mesh bit for bit, for a whole cell and a coarsened one; the slabs' transform
    equals SciPy's on the whole grid wherever it is within reach, and exceeds the reach elsewhere."""
    skin, _, _ = close_rims(_noisy_ball())
    v, f = np.asarray(skin.vertices, float), np.asarray(skin.faces, np.int64)
    whole = off.offset_field(v, f, 2.0, cell, slabs=1)
    for slabs in (2, 3):
        cut = off.offset_field(v, f, 2.0, cell, slabs=slabs)
        for a, b in zip(whole, cut):
            np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(1)
    unmarked = rng.random((90, 40, 50)) > 0.002
    reach = 8 * cell
    from scipy import ndimage

    reference = ndimage.distance_transform_edt(unmarked, sampling=cell)
    field, also = off._distance_field(unmarked, cell, reach, also=lambda: "done", slabs=2)
    near = reference <= reach
    np.testing.assert_array_equal(field[near], reference[near])
    assert (field[~near] > reach).all() and also == "done"


def test_the_offset_is_the_same_with_one_thread(monkeypatch):
    """SPLINTCAD_WORKERS=1 runs the offset's side-by-side jobs one after the other: the same mesh."""
    skin = _noisy_ball()
    two, _ = offset_surface(skin, 2.0)
    monkeypatch.setenv("SPLINTCAD_WORKERS", "1")
    one, _ = offset_surface(skin, 2.0)
    np.testing.assert_array_equal(one.vertices, two.vertices)
    np.testing.assert_array_equal(one.faces, two.faces)
