"""Fuse, split and export: valid closed parts, no overlap, volumes add up, coaxial holes,
holders fused to the lattice; on a small tube, the synthetic example (slow) and the
real wrist (slow, when ../shared/data exists)."""

import shutil
from pathlib import Path

import build123d as bd
import numpy as np
import pytest
from tube_lattice import lifted_tube

from splintcad.brep.solid import build_solid
from splintcad.params import DesignParams
from splintcad.parts.splint import Splint, as_part, make_splint
from splintcad.parts.split import COAXIAL_TOL_MM, VOLUME_REL_ERROR, common_volume, is_valid, solids_of, split, volume_and_centre

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def check_splint(s: Splint) -> None:
    """Everything issue 5 item 6 asks of a finished splint."""
    r = s.report
    assert [p.label for p in s.parts] == ["top", "bottom"]
    for p in s.parts:
        assert is_valid(p.wrapped) and len(p.solids()) == 1
        assert r["parts"][p.label]["closed"] and r["parts"][p.label]["valid"]
        # the reported volume sums its faces' (the far ones from the lattice solid to 1e-3 each): a weight to 1 mg
        assert volume_and_centre(p.wrapped, VOLUME_REL_ERROR)[0] == pytest.approx(r["parts"][p.label]["volume_mm3"],
                                                                                  rel=1e-5)
    # no overlap, checked on the B-reps
    assert common_volume(s.top.wrapped, s.bottom.wrapped) == pytest.approx(0.0, abs=1e-6)
    # unsplit = top + bottom + gap (+ dropped crumbs)
    total = r["parts"]["top"]["volume_mm3"] + r["parts"]["bottom"]["volume_mm3"]
    rest = r["gap_volume_mm3"] + r["dropped_fragments_volume_mm3"]
    assert total + rest == pytest.approx(r["unsplit_volume_mm3"], rel=1e-5)
    assert r["gap_volume_mm3"] > 0 if s.params.split_gap_mm > 0 else r["gap_volume_mm3"] == 0
    assert r["dropped_fragments_volume_mm3"] < 0.01 * total
    # each side of the plane: top above +gap/2, bottom below -gap/2 (vertices sampled)
    for p, sign in ((s.top, 1), (s.bottom, -1)):
        h = s.plane.signed_distance(np.array([tuple(v) for v in p.vertices()]))
        assert np.all(sign * h >= 0.5 * s.params.split_gap_mm - 1e-6)
    assert len(r["holders"]) == 2 * s.params.holders_per_side
    for h in r["holders"]:
        co = h["coaxiality"]
        assert co["found_top"] >= 1 and co["found_bottom"] >= 1
        assert co["max_offset_mm"] < COAXIAL_TOL_MM and co["max_angle_deg"] < 0.1
        assert co["between_halves_offset_mm"] < COAXIAL_TOL_MM
        assert h["bars_touched"] >= 1 and h["skin_clearance_mm"] > 0
    # every holder is fused: each half of each block is part of one solid with the bars
    assert r["parts"]["top"]["solids"] == 1 and r["parts"]["bottom"]["solids"] == 1
    assert r["unsplit_volume_mm3"] > r["lattice_volume_mm3"]


@pytest.fixture(scope="module")
def tube_splint():
    lattice, axis, skin = lifted_tube()
    solid = build_solid(lattice)
    return lattice, solid, make_splint(lattice, axis, skin, DesignParams(holders_per_side=2), solid=solid)


def test_tube_splint(tube_splint):
    s = tube_splint[2]
    check_splint(s)
    # the fast way: one general fuse of the faces near the holders and the gap, the rest left as it is
    assert s.report["split_method"] == "local" and not s.report["moved_holders"]
    local, of = map(int, s.report["split_local_faces"].split(" of "))
    assert 0 < local < of


def test_a_failed_local_split_moves_the_holders_then_falls_back(tube_splint, monkeypatch):
    """A local split whose check names a holder moves it on along its line and tries again; one that
    names none goes to the booleans of the whole solid. Both give the same checked parts."""
    import splintcad.parts.splint as sp
    from splintcad.parts.local_split import LocalSplitError

    lattice, solid, first = tube_splint
    calls = []

    def failing(*args, **kwargs):
        calls.append(1)
        raise LocalSplitError("an edge bounds 3 faces", (0,) if len(calls) == 1 else ())

    monkeypatch.setattr(sp, "split_local", failing)
    axis, skin = lifted_tube()[1:]
    s = make_splint(lattice, axis, skin, DesignParams(holders_per_side=2), solid=solid)
    check_splint(s)
    r = s.report
    assert len(calls) == 2 and r["split_method"] == "whole" and "3 faces" in r["split_local_error"]
    assert r["moved_holders"] == ["holder_a0"]
    moved = next(h for h in r["holders"] if h["name"] == "holder_a0")
    before = next(h for h in first.report["holders"] if h["name"] == "holder_a0")
    assert abs(moved["t_mm"] - before["t_mm"]) >= 0.5
    assert r["total_weight_g"] == pytest.approx(first.report["total_weight_g"], rel=0.02)


def test_holder_volumes_are_added(tube_splint):
    _, solid, s = tube_splint
    block = s.holders[0].template.part.volume
    added = s.report["unsplit_volume_mm3"] - solid.volume_mm3
    # each block adds less than its volume (it overlaps bars) and the holes are cut
    assert 0.5 * 4 * block < added < 4 * block


def test_step_and_cadquery(tube_splint, tmp_path):
    from splintcad.export import export_step

    s = tube_splint[2]
    export_step({p.label: bd.Part(p.wrapped) for p in s.parts}, tmp_path / "splint.step")
    text = (tmp_path / "splint.step").read_text()
    assert "PRODUCT('top'" in text and "PRODUCT('bottom'" in text
    back = bd.import_step(tmp_path / "splint.step")
    assert len(back.solids()) == 2
    asm = s.to_cadquery()
    assert [c.name for c in asm.children] == ["top", "bottom"]
    wp = s.workplanes()
    assert wp["top"].val().isValid()
    assert s.part("bottom") is s.bottom


def test_export_writes_four_files(tube_splint, tmp_path):
    import trimesh

    s = tube_splint[2]
    out = s.export(tmp_path)
    assert sorted(out) == ["bottom.stl", "splint.3mf", "splint.step", "top.stl"]
    from splintcad.export import closed_surface

    for name in ("top", "bottom"):
        # A closed 2-manifold: every edge used by exactly two triangles, matched by its reverse.
        mesh = trimesh.load(tmp_path / f"{name}.stl")
        assert closed_surface(mesh.faces) == (True, 0) and mesh.is_watertight
        assert s.mesh_facts()[name]["triangles"] == len(mesh.faces)
    assert sorted(trimesh.load(tmp_path / "splint.3mf").geometry) == ["bottom", "top"]
    assert not list(tmp_path.glob(".*"))  # no temporary files left
    assert s.parts[0].label == "top"  # exporting did not relabel the parts


@pytest.mark.skipif(shutil.which("freecadcmd") is None, reason="freecadcmd not installed")
def test_freecad_reads_the_step(tube_splint, tmp_path):
    from test_export import freecad_solids

    s = tube_splint[2]
    whole, solids = freecad_solids(s.export_step(tmp_path / "splint.step"))
    assert whole == "WHOLE 2 True"
    assert [x[:2] for x in solids] == [("top", True), ("bottom", True)]
    for label, _valid, volume in solids:
        assert volume == pytest.approx(s.part(label).volume, rel=1e-4)


def test_split_drops_loose_caps_and_conserves_volume():
    """A node sphere just below the plane whose bar goes down leaves a cap above it:
    a loose crumb that is dropped and reported, and the volumes still add up."""
    from splintcad.parts.holders import SplitPlane

    body = bd.Pos(0, 0, 10) * bd.Box(40, 10, 20) + bd.Pos(0, 0, -10) * bd.Box(40, 10, 20)
    body = body - bd.Box(30, 20, 4)  # a slot through the middle: two slabs joined at the ends
    node = bd.Pos(0, 0, -1.5) * bd.Sphere(2.5)  # in the slot, touching the lower slab only
    shape = (body + node + bd.Pos(0, 0, -3) * bd.Cylinder(1.5, 3)).wrapped
    plane = SplitPlane(np.zeros(3), np.array([0.0, 0, 1]), np.array([1.0, 0, 0]), np.array([0.0, 1, 0]), 0.0)
    for gap in (0.0, 0.3):
        res = split(shape, plane, gap)
        assert len(res.dropped["top"]) == 1 and not res.dropped["bottom"]
        top, bottom = volume_and_centre(res.top)[0], volume_and_centre(res.bottom)[0]
        total = top + bottom + res.gap_volume_mm3 + sum(res.dropped["top"])
        assert total == pytest.approx(volume_and_centre(shape)[0], rel=1e-7)
        assert len(solids_of(res.top)) == 1 and is_valid(res.top)
        assert as_part(res.top, "top").volume == pytest.approx(top)


def test_gap_volume_is_the_slab():
    from splintcad.parts.holders import SplitPlane

    box = bd.Box(20, 10, 30).wrapped
    plane = SplitPlane(np.zeros(3), np.array([0.0, 0, 1]), np.array([1.0, 0, 0]), np.array([0.0, 1, 0]), 0.0)
    res = split(box, plane, 0.3)
    assert res.gap_volume_mm3 == pytest.approx(20 * 10 * 0.3)
    assert volume_and_centre(res.top)[0] == pytest.approx(20 * 10 * 14.85)


def test_face_separation_in_closed_form_is_brepextremas():
    """The nearest point of a part's faces to the split plane, measured from their edges (lines,
    circles, ellipses in closed form) and a sphere's lowest point, is BRepExtrema's: a tilted bar
    (its nearest point inside an ellipse arc's range), a node sphere (nearest at its pole, inside
    the face), a box (parallel faces) and a sphere cut by a plane above its pole (nearest on the
    cut's circle, not the pole)."""
    from OCP.TopAbs import TopAbs_FACE

    from splintcad.brep.occ import subshapes
    from splintcad.parts.holders import SplitPlane
    from splintcad.parts.split import face_separation, separation

    normal = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    plane = SplitPlane(np.array([1.0, -2.0, 0.5]), normal, np.array([1.0, 0, -0.2]), np.array([0.0, 1, 0.1]), 0.0)
    bar = bd.Pos(3, 1, 9) * bd.Rot(35, 20, 0) * bd.Cylinder(2.0, 10)
    node = bd.Pos(-8, 4, 7) * bd.Sphere(2.5)
    box = bd.Pos(12, -6, 6) * bd.Rot(0, 0, 15) * bd.Box(6, 4, 3)
    cut = bd.Pos(-2, -9, 5) * bd.Sphere(3.0) - bd.Pos(-2, -9, 0) * bd.Box(20, 20, 7.2)
    for shape in (bar, node, box, cut):
        for side, moved in ((1, shape), (-1, bd.Pos(*(-30 * normal)) * shape)):
            faces = subshapes(moved.wrapped, TopAbs_FACE)
            exact = separation(moved.wrapped, plane)
            assert np.sign(exact) == side
            assert face_separation(faces, plane, side) == pytest.approx(exact, abs=1e-9)


# --------------------------------------------------------------------------- end to end

# The foot-and-ankle scan gets a sleeve on the foot (too little leg above the malleoli); its bars come
# up to 4.1 mm into the skin where that sleeve crosses the instep (issue 16, open): strict, so the
# test says when it is fixed.
REAL_SCANS = ["lowerleg_foot_kiri_2.stl", "foot_ankle_kiri_1.stl"]


def built(cached_build, source):
    """The cached full build of ``source``; a failure in a stage before the parts (loading, offset,
    trim, remesh of a scan those stages cannot take yet) skips, one in the parts or export fails."""
    import traceback

    from splintcad.errors import InputError, StageError

    try:
        return cached_build(source)
    except (InputError, StageError) as exc:
        where = "".join(traceback.format_tb(exc.__traceback__))
        if "splintcad/parts/" in where or "splintcad/export.py" in where:
            raise
        pytest.skip(f"{Path(str(source)).name}: the build stops before the parts stage: {exc}")


def check_build(result) -> None:
    """A full build's splint and files: parts, skin clearance measured from the STLs, STEP, 3MF."""
    import lib3mf
    import trimesh

    from splintcad.export import closed_surface
    from splintcad.parts.skin import OFFSET_TOLERANCE_MM, SkinDistance

    s = result.splint
    check_splint(s)
    facts = result.report["stages"]["splint"]
    p = result.params
    skin = SkinDistance.of(result.scan)
    required = p.clearance_mm - OFFSET_TOLERANCE_MM
    assert facts["skin_clearance"]["min_mm"] >= required - 1e-6
    for h in facts["holders"]:
        assert h["skin_clearance_mm"] >= p.holder_clearance_mm - 0.1
    out = Path(result.outdir)
    for name in ("top", "bottom"):
        mesh = trimesh.load(out / f"{name}.stl")
        assert closed_surface(mesh.faces) == (True, 0) and mesh.is_watertight  # a closed 2-manifold
        assert facts["stl"][name]["triangles"] == len(mesh.faces)
        assert 0 < facts["stl"][name]["chordal_deviation_mm"] < 2 * p.stl_deflection_mm
        # measured from the STL against the skin: nothing presses in
        assert skin.distance(mesh.vertices).min() >= required - 0.01
    back = bd.import_step(out / "splint.step")
    assert back.label == "splint" and [c.label for c in back.children] == ["top", "bottom"]
    for child in back.children:
        assert child.is_valid and child.color is not None
        assert child.volume == pytest.approx(s.part(child.label).volume, rel=1e-4)
    assert sorted(trimesh.load(out / "splint.3mf").geometry) == ["bottom", "top"]
    model = lib3mf.get_wrapper().CreateModel()
    model.QueryReader("3mf").ReadFromFile(str(out / "splint.3mf"))
    objects, names = model.GetMeshObjects(), []
    while objects.MoveNext():
        names.append(objects.GetCurrentMeshObject().GetName())
    assert names == ["top", "bottom"]
    check_pickle(s)


def check_pickle(s: Splint) -> None:
    """The whole Splint crosses a process boundary: parts, holders (their fitted parts failed in
    build123d's own BinTools pickling on the wrist), placements and report."""
    import pickle

    back = pickle.loads(pickle.dumps(s))
    assert [p.label for p in back.parts] == ["top", "bottom"] and back.report == s.report
    for a, b in zip(back.parts, s.parts):
        # OCCT integrates the read-back faces again: 1.3e-9 apart on kiri_1's foot sleeve; the example's
        # lattice solid alone (its B-spline hub faces) comes back from BRep text 9e-10 (relative) lighter.
        assert a.volume == pytest.approx(b.volume, rel=1e-8)
    for a, b in zip(back.holders, s.holders):
        assert a.part.volume == pytest.approx(b.part.volume, rel=1e-9) and a.hole_axes == b.hole_axes
        assert tuple(a.location.position) == pytest.approx(tuple(b.location.position))


@pytest.mark.slow
def test_synthetic_example(cached_build):
    result = built(cached_build, "example")
    check_build(result)
    assert 80 < result.report["stages"]["splint"]["total_weight_g"] < 200


@pytest.mark.slow
def test_real_wrist(cached_build, wrist_scan_path):
    """The paper's wrist scan: before the clearance stage its straight bars cut chords up to 2.2 mm
    into the skin; about the paper's region (126 g with holders there)."""
    result = built(cached_build, wrist_scan_path)
    check_build(result)
    assert 60 < result.report["stages"]["splint"]["total_weight_g"] < 170
    assert result.report["stages"]["clearance"]["clearance_before_mm"] < -1.0


@pytest.mark.slow
@pytest.mark.parametrize("name", REAL_SCANS)
def test_curved_real_scans(cached_build, name):
    """A lower leg and a foot with ankle: curved limbs where a flat holder block entered the skin."""
    from conftest import SCANS

    check_build(built(cached_build, SCANS / name))


def test_the_splint_survives_pickling(tube_splint):
    check_pickle(tube_splint[2])


def test_parts_survive_pickling(tube_splint):
    """As BRep text (build123d's own pickling failed in BinTools_ShapeSet::ReadGeometry on split parts)."""
    import pickle

    s = tube_splint[2]
    for p in s.parts:
        back = pickle.loads(pickle.dumps(p))
        assert back.label == p.label and is_valid(back.wrapped)
        assert back.volume == pytest.approx(p.volume, rel=1e-9)
        assert len(back.faces()) == len(p.faces())


def test_the_local_split_in_two_jobs_is_the_one_fuse(tube_splint, monkeypatch):
    """The local faces fused in two groups of jobs, each in a forked process, give the parts one fuse
    gives (their edges put back in place of the jobs' copies: closed, valid, the same volumes); the
    same bytes whether the jobs run side by side or one after the other."""
    from splintcad.brep.occ import compound, from_binary, to_binary
    from splintcad.brep.workers import WORKERS_ENV
    from splintcad.parts.local_split import split_local
    from splintcad.parts.split import FaceBoxes, face_separation

    _, solid, s = tube_splint
    shapes = [to_binary(x) for x in [solid.part.wrapped] + [h.part.wrapped for h in s.holders]
              + [h.cutter.wrapped for h in s.holders]]
    k = len(s.holders)

    def fused(jobs):
        # Fresh shapes each time: a split raises tolerances and adds curves on its input's edges.
        lattice, *rest = (from_binary(x) for x in shapes)
        return split_local(lattice, solid.bars, rest[:k], rest[k:], s.plane, s.params.split_gap_mm,
                           face_volumes=solid.face_volumes, jobs=jobs)

    one, two = fused(1), fused(2)
    assert "jobs" in two.seconds and "jobs" not in one.seconds  # two jobs ran
    for name in ("top", "bottom"):
        a, b = getattr(one, name), getattr(two, name)
        assert is_valid(b) and len(solids_of(b)) == 1
        assert two.volumes[name] == pytest.approx(one.volumes[name], rel=1e-9)
        assert volume_and_centre(b, VOLUME_REL_ERROR)[0] == pytest.approx(two.volumes[name], rel=1e-5)
    assert two.unsplit_volume_mm3 == pytest.approx(one.unsplit_volume_mm3, rel=1e-9)
    assert two.gap_volume_mm3 == pytest.approx(one.gap_volume_mm3, rel=1e-9)
    # The jobs' distances from the plane and boxes are those of the parts' faces made by the fuse.
    for r in (one, two):
        for name, sign in (("top", 1), ("bottom", -1)):
            near = FaceBoxes(compound(r.near_faces[name]))
            assert r.apart[name] == face_separation(near.faces, s.plane, sign)
            assert sign * r.apart[name] >= 0.5 * s.params.split_gap_mm - 1e-6
            assert np.allclose(r.near_boxes[name], near.boxes, atol=1e-6)
    monkeypatch.setenv(WORKERS_ENV, "1")
    again = fused(2)
    assert [to_binary(again.top), to_binary(again.bottom)] == [to_binary(two.top), to_binary(two.bottom)]


def test_merge_rechecks_a_jobs_faces_where_another_job_raised_a_tolerance():
    """A job's faces that got the parent's own edges back are checked again only when one of those
    edges or vertices is now more tolerant than the job checked it at; then a bad face is caught."""
    import build123d as bd
    from OCP.BRep import BRep_Builder, BRep_Tool
    from OCP.Geom import Geom_Line
    from OCP.gp import gp_Dir, gp_Pnt
    from OCP.TopAbs import TopAbs_EDGE

    from splintcad.brep.occ import subshapes
    from splintcad.parts.local_split import LocalSplitError, _recheck

    face = bd.Box(10, 10, 10).faces()[0].wrapped
    edge = subshapes(face, TopAbs_EDGE)[0]
    tol = BRep_Tool.Tolerance_s(edge)
    builder = BRep_Builder()
    builder.UpdateEdge(edge, Geom_Line(gp_Pnt(3.0, 3.0, 3.0), gp_Dir(1, 1, 1)), tol)  # its 3D curve off its face
    assert not is_valid(face)
    _recheck([(None, [face], [(edge, tol)])])  # as the job checked it: not again
    builder.UpdateEdge(edge, 2 * tol)  # another job raised it
    with pytest.raises(LocalSplitError, match="edges put back"):
        _recheck([(None, [face], [(edge, tol)])])


def test_holders_placed_beside_the_solid_are_the_ones_placed_in_the_stage(tube_splint, monkeypatch):
    """A HolderJob started on the lattice, skin and bars (in a forked process) gives the parts and the
    report make_splint gives placing the holders itself; one started on other inputs does not serve."""
    from dataclasses import replace

    from splintcad.brep.occ import from_binary, to_binary
    from splintcad.brep.workers import WORKERS_ENV
    from splintcad.parts.splint import HolderJob

    monkeypatch.setenv(WORKERS_ENV, "2")
    lattice, solid, _ = tube_splint
    _, axis, skin = lifted_tube()
    params = DesignParams(holders_per_side=2)
    data = to_binary(solid.part.wrapped)

    def fresh():  # a split raises tolerances and adds curves on its input's edges
        return replace(solid, part=bd.Part(from_binary(data)))

    job = HolderJob(lattice, axis, skin, params, solid.bars)
    assert job.serves(lattice, skin, params, solid.bars, None, None)
    assert not job.serves(lattice, skin, DesignParams(holders_per_side=3), solid.bars, None, None)
    early = make_splint(lattice, axis, skin, params, solid=fresh(), holders=job)
    assert job._pool is None  # its process ended
    late = make_splint(lattice, axis, skin, params, solid=fresh())
    assert [to_binary(p.wrapped) for p in early.parts] == [to_binary(p.wrapped) for p in late.parts]
    assert early.report["holders"] == late.report["holders"]
    other = HolderJob(lattice, axis, skin, DesignParams(holders_per_side=1), solid.bars)
    assert not other.serves(lattice, skin, params, solid.bars, None, None)
    other.close()  # what make_splint does with it: its process ended at once
    assert other._pool is None
