"""Stage 1: loading, units and repair."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from splintcad.errors import InputError
from splintcad.mesh.scan import infer_units, load_scan, piece_shape, prepare_scan
from splintcad.synthetic import forearm


@pytest.fixture(scope="module")
def skin() -> trimesh.Trimesh:
    return forearm()


@pytest.mark.parametrize("unit,scale", [("mm", 1.0), ("m", 0.001)])
def test_units_inferred_from_size(tmp_path, skin, unit, scale):
    scaled = skin.copy()
    scaled.apply_scale(scale)
    path = tmp_path / f"forearm_{unit}.ply"
    scaled.export(path)
    mesh, rep = load_scan(path)
    assert rep.units == unit and rep.units_inferred
    assert np.allclose(np.ptp(mesh.vertices, axis=0), np.ptp(skin.vertices, axis=0), rtol=1e-5)


def test_cm_is_preferred_to_inches_when_both_fit(skin):
    # In cm the forearm is 25 units long: as cm 250 mm, as inches 635 mm, both a limb: cm it is.
    scaled = skin.copy()
    scaled.apply_scale(0.1)
    length = np.ptp(skin.vertices, axis=0).max()
    mesh, rep = prepare_scan(scaled, source="forearm_cm.stl")
    assert rep.units == "cm" and rep.units_inferred
    assert np.ptp(mesh.vertices, axis=0).max() == pytest.approx(length, rel=1e-3)
    assert rep.unit_sizes_mm["in"][0] == pytest.approx(2.54 * rep.unit_sizes_mm["cm"][0], rel=1e-3)
    mesh, rep = prepare_scan(scaled, "in")
    assert rep.units == "in" and np.ptp(mesh.vertices, axis=0).max() == pytest.approx(2.54 * length, rel=1e-3)
    mesh, rep = prepare_scan(scaled, scale_mm_per_unit=25.4)
    assert rep.units == "scale" and rep.scale_to_mm == 25.4


def test_ambiguous_metric_units_are_refused_with_the_sizes():
    # A cylinder 100 x 30 units: as mm a small forearm, as cm a 1 m x 30 cm thigh.
    piece = trimesh.creation.cylinder(radius=15.0, height=100.0, sections=48)
    with pytest.raises(InputError, match="ambiguous") as err:
        prepare_scan(piece, source="segment.stl")
    message = str(err.value)
    assert "segment.stl" in message and "--units mm" in message and "--units cm" in message
    assert "mm: 100 x 30 mm" in message and "cm: 1000 x 300 mm" in message and "in: 2540" in message
    mesh, rep = prepare_scan(piece, "mm")
    assert rep.units == "mm"


def test_units_given_explicitly_override_inference(tmp_path, skin):
    path = tmp_path / "forearm.stl"
    skin.export(path)
    mesh, rep = load_scan(path, units="cm")
    assert rep.units == "cm" and not rep.units_inferred
    assert np.ptp(mesh.vertices, axis=0).max() == pytest.approx(10 * np.ptp(skin.vertices, axis=0).max(), rel=1e-5)


def test_size_that_fits_no_unit_lists_each_units_size(skin):
    scaled = skin.copy()
    scaled.apply_scale(20.0)  # 5 m long in mm, 50 m in cm ...
    with pytest.raises(InputError, match="fits no unit") as err:
        prepare_scan(scaled)
    assert all(f"{u}: " in str(err.value) for u in ("mm", "cm", "m", "in")) and "--scale" in str(err.value)
    mesh, rep = prepare_scan(scaled, scale_mm_per_unit=0.05)
    assert np.ptp(mesh.vertices, axis=0).max() == pytest.approx(np.ptp(skin.vertices, axis=0).max(), rel=1e-6)


def test_infer_units_needs_a_limb_shape():
    cube = trimesh.creation.box((10.0, 10.0, 10.0))
    with pytest.raises(ValueError, match="not a limb in any unit"):
        infer_units([piece_shape(cube)])
    for units in ("auto", "mm", "cm", "in"):
        with pytest.raises(InputError, match="not a limb|no piece of the scan is a limb"):
            prepare_scan(cube, units)


def test_far_scans_are_moved_to_the_same_frame_of_work(skin):
    shift = np.array([1e6, -2e6, 3e6])
    moved = skin.copy()
    moved.apply_translation(shift)
    mesh, rep = prepare_scan(moved)  # far from its origin: moved back by a multiple of 1000 mm
    assert rep.origin_mm == (1e6, -2e6, 3e6)
    plain, plain_rep = prepare_scan(skin)
    assert plain_rep.origin_mm == (0.0, 0.0, 0.0)  # near the origin: used in place
    np.testing.assert_array_equal(mesh.vertices, plain.vertices)  # bit for bit
    np.testing.assert_array_equal(mesh.faces, plain.faces)
    assert np.abs(plain.vertices - skin.vertices).max() < 1e-3  # rounded to about 1 um


def test_limb_chosen_by_shape_not_size(skin):
    # A table plate larger than the limb (by area and extent) is not a limb: flat.
    plate = trimesh.creation.box((500.0, 400.0, 3.0))
    plate.apply_translation([0, 0, skin.bounds[0][2] - 20])
    mesh, rep = prepare_scan(trimesh.util.concatenate([skin, plate]))
    assert rep.dropped_components == 1 and rep.dropped_faces == len(plate.faces)
    assert mesh.area == pytest.approx(skin.area, rel=1e-6)


def test_two_limbs_are_refused(skin):
    other = skin.copy()
    other.apply_translation([0, 200.0, 0])
    with pytest.raises(InputError, match="2 limb-like pieces"):
        prepare_scan(trimesh.util.concatenate([skin, other]), source="two.stl")


def test_non_manifold_and_duplicate_faces_are_repaired_and_counted(skin):
    # A flap (two triangles) on an edge of the skin: that edge has four faces.
    a, b = skin.faces[0][:2]
    far = skin.vertices[[a, b]].mean(axis=0) + [0.0, 0.0, 40.0]
    line = far + np.outer([1.0, 2.0, 3.0], [0.0, 10.0, 0.0])  # a zero-area triangle
    vertices = np.vstack([skin.vertices, far, far + [5.0, 0, 0], line])
    n = len(skin.vertices)
    faces = np.vstack([skin.faces, [[a, b, n], [b, n + 1, n]], skin.faces[:10], [[n + 2, n + 3, n + 4]]])
    mesh, rep = prepare_scan(trimesh.Trimesh(vertices, faces, process=False))
    assert rep.non_manifold_edges >= 1 and rep.removed_duplicate_faces == 10 and rep.removed_degenerate_faces == 1
    edges = np.sort(mesh.edges, axis=1)
    assert np.unique(edges, axis=0, return_counts=True)[1].max() == 2
    assert mesh.area == pytest.approx(skin.area, rel=1e-3)


def test_dense_scans_are_decimated(skin, monkeypatch):
    from splintcad.mesh import scan

    monkeypatch.setattr(scan, "DENSE_FACES", len(skin.faces) // 4)
    mesh, rep = prepare_scan(skin)
    assert rep.decimated_from_faces == len(skin.faces) and len(mesh.faces) <= len(skin.faces) // 4
    assert mesh.volume == pytest.approx(skin.volume, rel=1e-2)


def test_stl_duplicate_vertices_are_merged(tmp_path, skin):
    path = tmp_path / "forearm.stl"  # STL stores every triangle's corners separately
    skin.export(path)
    mesh, rep = load_scan(path)
    assert rep.merged_vertices > 0
    assert len(mesh.vertices) == len(skin.vertices)
    assert rep.watertight


def test_inverted_normals_and_inconsistent_winding_are_fixed(skin):
    inverted = skin.copy()
    inverted.invert()
    mesh, rep = prepare_scan(inverted)
    assert rep.flipped_normals and mesh.volume > 0

    mixed = skin.copy()
    faces = mixed.faces.copy()
    faces[::7] = faces[::7, ::-1]  # every 7th triangle wound backwards
    mixed = trimesh.Trimesh(mixed.vertices, faces, process=False)
    assert not mixed.is_winding_consistent
    mesh, rep = prepare_scan(mixed)
    assert rep.fixed_winding and mesh.is_winding_consistent and mesh.volume > 0


def test_small_holes_filled_and_debris_dropped(skin):
    # Two holes: the fans of triangles around two vertices are missing.
    keep = ~np.isin(skin.faces, [3000, 7000]).any(axis=1)
    holed = trimesh.Trimesh(skin.vertices, skin.faces[keep], process=False)
    debris = trimesh.creation.icosphere(subdivisions=2, radius=3.0)
    debris.apply_translation(skin.bounds[1] + 30)
    scan = trimesh.util.concatenate([holed, debris])
    mesh, rep = prepare_scan(scan)
    assert rep.dropped_components == 1 and rep.dropped_faces == len(debris.faces)
    assert rep.filled_holes == 2 and rep.watertight
    assert mesh.volume == pytest.approx(skin.volume, rel=1e-3)


def test_bad_files_name_the_file(tmp_path):
    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")
    garbage = tmp_path / "garbage.obj"
    garbage.write_text("this is not a mesh\n")
    points = tmp_path / "points.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((50, 3)) * 100).export(points)
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    for path, problem in [(empty, "empty"), (garbage, "no triangles"), (points, "no triangles"),
                          (text, "unsupported format"), (tmp_path / "missing.stl", "no such file")]:
        with pytest.raises(InputError) as err:
            load_scan(path)
        assert str(path) in str(err.value) and problem in str(err.value)


def test_a_thin_shell_is_built_on_its_outer_wall():
    """A tube with 2.5 mm walls (a cast scanned inside and out, its rims square) parts at its rims'
    creases into two nested walls: the outer one is kept, the inner one and the rims counted."""
    shell = trimesh.creation.annulus(r_min=27.5, r_max=30.0, height=200.0, sections=64)
    mesh, rep = prepare_scan(shell, source="cast.stl")
    radius = np.linalg.norm(mesh.vertices[:, :2] - mesh.vertices[:, :2].mean(axis=0), axis=1)
    assert radius.min() > 29.9 and radius.max() < 30.1  # the outer wall only
    assert rep.shell_faces_removed == len(shell.faces) - 2 * 64 and rep.open_rims == 2  # 2 x 64 outside
    assert "outer wall kept" in rep.shell_reason and "2.5 mm thick" in rep.shell_reason
    mesh, rep = prepare_scan(trimesh.creation.cylinder(radius=30.0, height=200.0, sections=64))
    assert rep.units == "mm" and rep.watertight and rep.shell_faces_removed == 0 and not rep.shell_reason


def test_a_thin_shell_without_separate_walls_is_refused():
    """A 2.5 mm shell whose rims are rounded (no crease between its walls) cannot be parted: refused."""
    ends = [(28.75 + 1.25 * np.cos(a), z + 1.25 * np.sin(a) * s_)
            for z, s_, angles in ((200.0, 1, np.linspace(0, np.pi, 9)), (0.0, -1, np.linspace(np.pi, 0, 9)))
            for a in angles]
    profile = np.array(ends + [ends[0]])
    shell = trimesh.creation.revolve(profile, sections=64)
    with pytest.raises(InputError, match=r"thin shell.*\(2\.\d mm thick on average.*do not part") as err:
        prepare_scan(shell, source="socket.stl")
    assert "socket.stl" in str(err.value)