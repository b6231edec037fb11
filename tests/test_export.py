"""Export: STEP names and units, watertight STL with absolute deflection, 3MF, weight."""

import io
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh
from test_solid import cylinder_patch

from splintcad.brep.solid import build_solid
from splintcad.errors import StageError
from splintcad.export import export_3mf, export_step, export_stl, weight_g, zip_with_fixed_dates


@pytest.fixture(scope="module")
def part():
    return build_solid(cylinder_patch(4, 3), workers=1).part


def test_weight():
    assert weight_g(1000.0) == pytest.approx(1.24)
    assert weight_g(1000.0, 1.0) == pytest.approx(1.0)


def test_step_is_mm_and_named(part, tmp_path):
    path = export_step(part, tmp_path / "splint.step")
    text = path.read_text(errors="replace")
    assert "PRODUCT('splint'" in text
    assert ".MILLI." in text
    assert "PCURVE" not in text and "EDGE_CURVE" in text  # 3D curves only: a third of the file
    again = export_step(part, tmp_path / "again.step").read_text(errors="replace")
    assert again == text  # fixed timestamp: same shape, same file
    from build123d import import_step
    assert import_step(path).volume == pytest.approx(part.volume, rel=1e-4)


def test_assembly_step_is_the_same_file_every_time(part, tmp_path):
    """OCCT numbers assembly occurrences from a counter that lasts as long as the process; written
    twice in one process (a batch script), the same two-part assembly is still the same file."""
    from build123d import Pos

    parts = {"top": part, "bottom": Pos(0, 0, 50) * part}
    first = export_step(parts, tmp_path / "first.step").read_bytes()
    again = export_step(parts, tmp_path / "again.step").read_bytes()
    assert b"NEXT_ASSEMBLY_USAGE_OCCURRENCE('1'" in first
    assert again == first


def test_occurrences_are_renumbered_whatever_their_wrapping():
    """OCCT wraps an entity's line by its length, so an occurrence id of more digits moves the wrap."""
    from splintcad.export import renumber_occurrences

    short = b"#9 = NEXT_ASSEMBLY_USAGE_OCCURRENCE('7','=>[0:1:1:2]','',#5,#91437,$\n);\n#10 = X;\n"
    long_ = b"#9 = NEXT_ASSEMBLY_USAGE_OCCURRENCE('1234','=>[0:1:1:2]',\n'',#5,#91437,$);\n#10 = X;\n"
    want = b"#9 = NEXT_ASSEMBLY_USAGE_OCCURRENCE('1','=>[0:1:1:2]','',#5,#91437,$);\n#10 = X;\n"
    assert renumber_occurrences(short) == renumber_occurrences(long_) == want


def test_step_reads_back_same_volume(tmp_path):
    """The node spheres' frames decide whether STEP reads back right: with the
    pole axis farthest from the bars three sphere faces of this lattice came
    back with the wrong region (3245.7 -> 2983.9 mm3)."""
    from build123d import import_step
    for nu, nv in ((4, 3), (5, 4)):
        part = build_solid(cylinder_patch(nu, nv), workers=1).part
        back = import_step(export_step(part, tmp_path / f"s{nu}{nv}.step"))
        assert back.volume == pytest.approx(part.volume, rel=1e-6)
        assert len(back.faces()) == len(part.faces())


def test_step_of_split_halves_reads_back(part, tmp_path):
    """Halves cut by a plane (like the split stage's top and bottom) as one assembly."""
    from build123d import Keep, Plane, import_step
    centre = part.center()
    top = part.split(Plane.XY.offset(centre.Z), keep=Keep.TOP)
    bottom = part.split(Plane.XY.offset(centre.Z), keep=Keep.BOTTOM)
    assert top.volume + bottom.volume == pytest.approx(part.volume, rel=1e-6)
    back = import_step(export_step({"top": top, "bottom": bottom}, tmp_path / "halves.step"))
    assert back.volume == pytest.approx(part.volume, rel=1e-6)


def test_step_assembly_tree_names_colours_header(part, tmp_path):
    """splint -> top, bottom with no nameless level: each child is the part's solid, named and coloured."""
    from build123d import Box, Pos, Solid, import_step

    from splintcad import __version__
    from splintcad.export import PART_COLOURS

    parts = {"top": part, "bottom": Pos(0, 0, 60) * Box(10, 20, 30)}
    path = export_step(parts, tmp_path / "splint.step")
    text = path.read_text(errors="replace")
    assert f"'splintcad {__version__}'" in text.split("ENDSEC;")[0]  # header: originating system
    back = import_step(path)
    assert back.label == "splint"
    assert [c.label for c in back.children] == ["top", "bottom"]
    for child in back.children:
        assert isinstance(child, Solid) and not child.children  # the solid itself, no wrapper level
        assert child.is_valid
        assert child.volume == pytest.approx(parts[child.label].volume, rel=1e-6)
        r, g, b, _a = child.color.to_tuple()
        assert (r, g, b) == pytest.approx(PART_COLOURS[child.label], abs=1e-3)


FREECAD_SCRIPT = """
import FreeCAD, Import, Part
FreeCAD.ParamGet("User parameter:BaseApp/Preferences/Mod/Import").SetBool("UseLinkGroup", False)
whole = Part.Shape()
whole.read({path!r})
print("WHOLE", len(whole.Solids), whole.isValid())
Import.open({path!r})  # Import.insert segfaults in Debian's FreeCAD 0.20 console mode
for o in FreeCAD.ActiveDocument.Objects:
    if o.TypeId == "Part::Feature":
        print("SOLID", o.Label, len(o.Shape.Solids), o.Shape.isValid(), round(o.Shape.Volume, 3))
"""


def freecad_solids(path) -> tuple[str, list[tuple[str, bool, float]]]:
    """(whole-file line, [(label, valid, volume)] of the Part::Feature objects) FreeCAD reads from a STEP."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "read.py"
        script.write_text(FREECAD_SCRIPT.format(path=str(path)))
        res = subprocess.run(["freecadcmd", str(script)], capture_output=True, text=True, timeout=600)
    whole = next((ln for ln in res.stdout.splitlines() if ln.startswith("WHOLE")), res.stdout + res.stderr)
    solids = [ln.split() for ln in res.stdout.splitlines() if ln.startswith("SOLID")]
    return whole, [(f[1], f[2] == "1" and f[3] == "True", float(f[4])) for f in solids]


@pytest.mark.skipif(shutil.which("freecadcmd") is None, reason="freecadcmd not installed")
def test_freecad_reads_named_solids(part, tmp_path):
    from build123d import Box, Pos

    parts = {"top": part, "bottom": Pos(0, 0, 60) * Box(10, 20, 30)}
    whole, solids = freecad_solids(export_step(parts, tmp_path / "splint.step"))
    assert whole == "WHOLE 2 True"
    assert [s[:2] for s in solids] == [("top", True), ("bottom", True)]
    for label, _valid, volume in solids:
        assert volume == pytest.approx(parts[label].volume, rel=1e-4)


def test_step_assembly_keeps_part_names(part, tmp_path):
    top = part.moved(part.location)
    bottom = part.translate((0, 0, 100))
    text = export_step({"top": top, "bottom": bottom}, tmp_path / "two.step").read_text(errors="replace")
    assert "PRODUCT('top'" in text and "PRODUCT('bottom'" in text


def test_stl_watertight_and_absolute_deflection(part, tmp_path):
    coarse = trimesh.load(export_stl(part, tmp_path / "coarse.stl", deflection_mm=0.2, angular_deflection_deg=60))
    fine = trimesh.load(export_stl(part, tmp_path / "fine.stl", deflection_mm=0.01, angular_deflection_deg=60))
    assert coarse.is_watertight and fine.is_watertight
    assert len(fine.faces) > 2 * len(coarse.faces)
    assert fine.volume == pytest.approx(part.volume, rel=0.005)
    # Absolute deflection: inscribed facets lie at most deflection_mm inside the surface.
    assert 0 < part.volume - fine.volume < 0.01 * fine.area
    assert 0 < part.volume - coarse.volume < 0.2 * coarse.area


def test_bad_stl_is_not_written(part, tmp_path):
    with pytest.raises(ValueError):
        export_stl(part, tmp_path / "bad.stl", deflection_mm=0)
    assert not list(tmp_path.iterdir())


def test_stl_not_watertight_raises(tmp_path):
    from build123d import Rectangle
    with pytest.raises(StageError, match="watertight"):
        export_stl(Rectangle(10, 10).face(), tmp_path / "open.stl")
    assert not list(tmp_path.iterdir())


def test_3mf_named_coloured_objects_in_mm(part, tmp_path):
    """top and bottom as two named, coloured mesh objects (no empty component objects), read back by
    trimesh and lib3mf with those names; the same parts give the same file."""
    import lib3mf
    from build123d import Pos

    from splintcad.export import PART_COLOURS

    parts = {"top": part, "bottom": Pos(0, 0, 60) * part}
    path = export_3mf(parts, tmp_path / "splint.3mf")
    assert export_3mf(parts, tmp_path / "again.3mf").read_bytes() == path.read_bytes()
    scene = trimesh.load(path)
    assert sorted(scene.geometry) == ["bottom", "top"]
    for mesh in scene.geometry.values():
        assert mesh.is_watertight and mesh.volume == pytest.approx(part.volume, rel=0.01)
    wrapper = lib3mf.get_wrapper()
    model = wrapper.CreateModel()
    model.QueryReader("3mf").ReadFromFile(str(path))
    assert model.GetUnit() == lib3mf.ModelUnit.MilliMeter
    assert model.GetComponentsObjects().Count() == 0
    objects = model.GetMeshObjects()
    names = []
    while objects.MoveNext():
        obj = objects.GetCurrentMeshObject()
        names.append(obj.GetName())
        assert obj.GetTriangleCount() > 100 and obj.IsManifoldAndOriented()
        group_id, index, has = obj.GetObjectLevelProperty()
        assert has
        colour = model.GetBaseMaterialGroupByID(group_id).GetDisplayColor(index)
        assert (colour.Red, colour.Green, colour.Blue) == tuple(round(255 * c) for c in PART_COLOURS[names[-1]])
    assert names == ["top", "bottom"]


def test_unpinch_flips_an_edge_two_sheets_share():
    """Two closed pyramids whose quads share the diagonal a-b: that edge is used four times; one
    quad's diagonal is flipped, and the mesh is closed with every edge used twice."""
    from splintcad.export import closed_surface, unpinch

    a, b, c, d, p = [-1, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, -1]
    pyramid = np.array([[0, 1, 2], [1, 0, 3], [2, 1, 4], [0, 2, 4], [3, 0, 4], [1, 3, 4]])
    co, si = np.cos(np.pi / 3), np.sin(np.pi / 3)
    turn = np.array([[1, 0, 0], [0, co, -si], [0, si, co]])  # 60 degrees about a-b (the x axis)
    first = np.array([a, b, c, d, p], float)
    vertices = np.vstack([first, (first[2:] @ turn.T)])
    second = np.where(pyramid < 2, pyramid, pyramid + 3)
    faces = np.vstack([pyramid, second])
    face_ids = np.array([0, 0, 1, 2, 3, 4, 5, 5, 6, 7, 8, 9])
    assert closed_surface(faces) == (True, 1)
    volume = trimesh.Trimesh(vertices, faces).volume
    same, flipped, flips, splits = unpinch(vertices, faces, face_ids)
    assert (flips, splits) == (1, 0) and closed_surface(flipped) == (True, 0)
    assert trimesh.Trimesh(same, flipped).volume == pytest.approx(volume)
    # Each triangle its own B-rep face (two B-rep edges between the same vertices): split instead.
    more, split, flips, splits = unpinch(vertices, faces, np.arange(len(faces)))
    assert (flips, splits) == (0, 1) and closed_surface(split) == (True, 0) and len(more) == len(vertices) + 1
    assert trimesh.Trimesh(more, split).volume == pytest.approx(volume, abs=1e-2)
    # Written as STL and merged by position, it stays a 2-manifold.
    merged = trimesh.Trimesh(more[split].reshape(-1, 3), np.arange(3 * len(split)).reshape(-1, 3))
    merged.merge_vertices()
    assert closed_surface(merged.faces) == (True, 0)


def test_part_mesh_reports_triangles_and_deviation(part):
    from splintcad.export import part_mesh

    m = part_mesh(part, 0.05)
    facts = m.facts()
    assert facts["triangles"] == len(m.faces) > 1000
    assert 0 < facts["chordal_deviation_mm"] < 0.1
    assert facts["closed_2_manifold"]


def test_triangulation_arrays_are_the_nodes_and_triangles_occt_hands_out(part, monkeypatch):
    """The triangulations read in bulk (BinTools' binary records) hold exactly the doubles and indices
    Poly_Triangulation hands out one at a time; a stream not as expected falls back to those calls,
    and brep_mesh gives the same mesh either way (a moved copy too: its faces have a location)."""
    import copy

    from build123d import Pos
    from OCP.BRep import BRep_Tool
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopLoc import TopLoc_Location

    from splintcad import export
    from splintcad.brep.occ import subshapes

    shape = copy.deepcopy(part)
    export._mesh_absolute(shape, 0.05, 30.0)
    tris = [BRep_Tool.Triangulation_s(f, TopLoc_Location()) for f in subshapes(shape.wrapped, TopAbs_FACE)]
    read, bulk = export._read_triangulations, []
    monkeypatch.setattr(export, "_read_triangulations", lambda data, t: bulk.append(read(data, t)) or bulk[-1])
    fast = export.triangulation_arrays(tris)
    assert len(bulk) == 1 and bulk[0] is not None  # read in bulk, not one at a time
    assert len(fast) == len(tris) > 10
    for tri, (nodes, triangles) in zip(tris, fast):
        assert np.array_equal(nodes, [tri.Node(i).Coord() for i in range(1, tri.NbNodes() + 1)])
        assert np.array_equal(triangles + 1, [tri.Triangle(i).Get() for i in range(1, tri.NbTriangles() + 1)])
    moved = Pos(0, 0, 50) * shape
    meshes = [export.brep_mesh(s.wrapped, return_face_ids=True) for s in (shape, moved)]
    monkeypatch.setattr(export, "_BINTOOLS_FORMAT", -1)  # as if OCCT wrote another format: one at a time
    slow = export.triangulation_arrays(tris)
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) for a, b in zip(fast, slow))
    for s, mesh in zip((shape, moved), meshes):
        assert all(np.array_equal(a, b) for a, b in zip(mesh, export.brep_mesh(s.wrapped, return_face_ids=True)))
    assert np.allclose(meshes[1][0], meshes[0][0] + [0, 0, 50])


def test_node_sphere_is_meshed_within_the_deflection_at_once():
    """A node sphere where three bars meet: BRepMesh keeps its first grid on a sphere unless it checks
    the deflection inside every face, which left it 0.076 mm off at 0.05 mm (meshed again finer)."""
    from build123d import Cylinder, Pos, Rot, Sphere

    from splintcad.export import part_mesh

    hub = Sphere(3.125)
    for turn in (0, 120, 240):
        hub = hub + Rot(0, 90, turn) * Pos(0, 0, 5) * Cylinder(2, 10)
    m = part_mesh(hub, 0.05)
    assert m.refinements == 0 and m.deflection_mm == 0.05
    assert m.chordal_deviation_mm <= 0.05


def test_part_meshes_in_workers_are_the_ones_made_here(part):
    """PartMeshJobs meshes each shape in a forked worker (serial BRepMesh) exactly as part_mesh does
    here (in OCCT's threads): the same vertices and triangles, handed out as each is done."""
    import copy

    from build123d import Pos

    from splintcad.export import PartMeshJobs, part_mesh

    # A copy of its own (a moved shape shares the faces, so meshing one would mesh both here).
    shapes = {"top": copy.deepcopy(part), "bottom": Pos(0, 0, 50) * copy.deepcopy(part)}
    jobs = PartMeshJobs(shapes, 0.05, workers=2)  # first: the workers mesh their own copies
    assert len(jobs) == 2
    first = next(jobs.completed())  # handed out as soon as it is done; result() then has it too
    assert jobs.running() in (0, 1)
    there = jobs.result()
    assert jobs.running() == 0
    assert list(there) == ["top", "bottom"] and there[first[0]] is first[1]
    for name, shape in shapes.items():
        here = part_mesh(shape, 0.05)
        assert np.array_equal(here.vertices, there[name].vertices) and np.array_equal(here.faces, there[name].faces)
        assert here.facts() == there[name].facts()
    # Without workers they are meshed here, one by one as asked for, in their order.
    assert [name for name, _ in PartMeshJobs(shapes, 0.05, workers=1).completed()] == ["top", "bottom"]


def _die(token, name):
    os._exit(3)


def test_part_meshes_of_a_dead_worker_are_made_here(part, monkeypatch):
    """A worker that dies (out of memory, say) breaks the pool: its parts are meshed in this process."""
    import copy

    from splintcad import export

    monkeypatch.setattr(export, "_mesh_in_worker", _die)
    out = export.PartMeshJobs({"top": copy.deepcopy(part), "bottom": copy.deepcopy(part)}, 0.05, workers=2).result()
    assert list(out) == ["top", "bottom"] and all(m.refinements == 0 and len(m.faces) > 1000 for m in out.values())


def test_3mf(part, tmp_path):
    # With the default 30 deg angular limit both B-rep routes came out 0.9-1.0 % short
    # (faceting of 2 mm bars), at the tolerance; 10 deg measures the mesh, not the facets.
    path = export_3mf(part, tmp_path / "splint.3mf", deflection_mm=0.05, angular_deflection_deg=10.0)
    scene = trimesh.load(path)
    mesh = trimesh.util.concatenate(list(scene.geometry.values()))
    assert mesh.volume == pytest.approx(part.volume, rel=0.01)
    # lib3mf gives its objects random UUIDs; the file gets fixed ones: same part, same file.
    again = export_3mf(part, tmp_path / "again.3mf", deflection_mm=0.05, angular_deflection_deg=10.0)
    assert again.read_bytes() == path.read_bytes()
    assert b'p:UUID="' in zipfile.ZipFile(again).read("3D/3dmodel.model")  # kept, not dropped


def test_closed_surface_and_crack_closing():
    from splintcad.export import close_cracks, closed_surface

    sphere = trimesh.creation.icosphere(subdivisions=2)
    assert closed_surface(sphere.faces) == (True, 0)
    cracked = sphere.faces[1:]  # one triangle missing: a 3-edge crack
    assert not closed_surface(cracked)[0]
    faces, n = close_cracks(sphere.vertices, cracked, 0.01)
    assert n == 0  # a whole missing triangle is an opening, not a crack
    sliver = sphere.vertices.copy()
    a, b, c = sphere.faces[0]
    sliver[c] = 0.5 * (sliver[a] + sliver[b]) + 1e-4  # squash the missing triangle to a sliver
    faces, n = close_cracks(sliver, cracked, 0.01)
    assert n == 1 and closed_surface(faces)[0]
    # A real opening (a whole cap of triangles gone) is larger than a crack: left open.
    cap = sphere.vertices[sphere.faces].mean(axis=1)[:, 2] > 0.5
    faces, n = close_cracks(sphere.vertices, sphere.faces[~cap], 0.01, max_edges=6)
    assert n == 0 and not closed_surface(faces)[0]
    flipped = sphere.faces.copy()
    flipped[0] = flipped[0, ::-1]  # inconsistent winding is not closed either
    assert not closed_surface(flipped)[0]


def test_colour_styles_are_in_a_fixed_order():
    """OCCT emits the colour style blocks in an order keyed by shape addresses, which differ between
    processes: the same blocks in either order give the same file."""
    from splintcad.export import order_styles

    head = b"#5 = X(#37,#386);\n"
    a = (b"#727 = MECHANICAL_DESIGN_GEOMETRIC_PRESENTATION_REPRESENTATION('',(#728)\n  ,#367);\n"
         b"#728 = STYLED_ITEM('color',(#729),#37);\n#729 = COLOUR_RGB('',0.9,0.7,0.4);\n")
    b = (b"#730 = MECHANICAL_DESIGN_GEOMETRIC_PRESENTATION_REPRESENTATION('',(#731),#716);\n"
         b"#731 = STYLED_ITEM('color',(#732),#386);\n#732 = COLOUR_RGB('',0.5,0.7,0.9);\n")
    b_first = (b"#727 = MECHANICAL_DESIGN_GEOMETRIC_PRESENTATION_REPRESENTATION('',(#728),#716);\n"
               b"#728 = STYLED_ITEM('color',(#729),#386);\n#729 = COLOUR_RGB('',0.5,0.7,0.9);\n"
               b"#730 = MECHANICAL_DESIGN_GEOMETRIC_PRESENTATION_REPRESENTATION('',(#731)\n  ,#367);\n"
               b"#731 = STYLED_ITEM('color',(#732),#37);\n#732 = COLOUR_RGB('',0.9,0.7,0.4);\n")
    tail = b"ENDSEC;\nEND-ISO-10303-21;\n"
    one, two = order_styles(head + a + b + tail), order_styles(head + b_first + tail)
    assert one == two
    assert one.count(b"\n#") == 6 and b"#37);" in one and b"('',0.9,0.7,0.4)" in one


DATA = Path(__file__).with_name("data")


@pytest.mark.parametrize("name", ["sliver_patch.brep", "cone_patch.brep"])
def test_sliver_face_brepmesh_leaves_bare_is_filled_from_its_edges(name):
    """Slivers the split left (the first face of each patch, with its neighbours): on seed 6's
    bottom part a bar's cylinder between its seam and two ellipses (5.6 um long, area 1.5e-7
    mm2); on the transradial stump's top part a strip of a countersink's cone (0.005 mm2, two
    edges). BRepMesh gives them no triangles, which stopped both builds ("a face has no
    triangulation"). Each is filled on the nodes its neighbours gave its edges: each edge of its
    triangles is used by exactly one other triangle, the other way round."""
    from splintcad.brep.occ import from_brep
    from splintcad.export import _mesh_absolute, brep_mesh

    shape = from_brep((DATA / name).read_bytes())
    assert _mesh_absolute(shape, 0.05, 30.0) == 1
    with pytest.raises(StageError, match="no triangulation"):
        brep_mesh(shape)
    vertices, faces, face_ids = brep_mesh(shape, return_face_ids=True, fill_tolerance_mm=0.05)
    sliver = faces[face_ids == 0]
    assert len(sliver) >= 1
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    keys, counts = np.unique(edges, axis=0, return_counts=True)
    use = {tuple(k): c for k, c in zip(keys.tolist(), counts.tolist())}
    assert all(use[tuple(sorted(e))] == 2 for e in sliver[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).tolist())
    # ... and wound against them: each directed edge of the sliver is matched by its reverse.
    directed = {tuple(e) for e in faces[face_ids != 0][:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).tolist()}
    own = sliver[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).tolist()
    assert not any(tuple(e) in directed for e in own)
    assert any((b, a) in directed for a, b in own)
    # A tolerance the fill cannot meet is refused, not met by a flat patch.
    with pytest.raises(StageError, match="off its surface"):
        brep_mesh(shape, fill_tolerance_mm=1e-12)


def test_slivers_collapsed_by_the_float32_merge_are_dropped_and_the_mesh_stays_closed():
    """A vertex 1e-11 mm from another (the same float32 position) splitting an edge: merging them leaves
    two triangles with a repeated vertex (3MF readers refuse them); dropping those gives back the
    closed mesh without the split."""
    from splintcad.export import closed_surface, drop_collapsed, merge_by_position

    ball = trimesh.creation.icosphere(subdivisions=1, radius=10.0)
    v, f = np.asarray(ball.vertices, float), np.asarray(ball.faces, np.int64)
    t1 = 0
    u, w, x = f[t1]
    t2 = next(i for i, g in enumerate(f) if i != t1 and u in g and w in g)  # the triangle across u-w
    y = next(k for k in f[t2] if k not in (u, w))
    m = len(v)
    v = np.vstack([v, v[u] * (1 + 1e-12)])  # next to u (zero coordinates stay zero: the same float32)
    split = np.array([[u, m, x], [m, w, x], [m, u, y], [w, m, y]])
    f = np.vstack([np.delete(f, [t1, t2], axis=0), split])
    assert closed_surface(f) == (True, 0)
    mv, mf = merge_by_position(v, f)
    repeated = (mf[:, 0] == mf[:, 1]) | (mf[:, 1] == mf[:, 2]) | (mf[:, 2] == mf[:, 0])
    assert repeated.sum() == 2
    kept, ids = drop_collapsed(mf, np.arange(len(mf)))
    assert len(kept) == len(ball.faces) and np.array_equal(ids, np.flatnonzero(~repeated))
    assert closed_surface(kept) == (True, 0)
    assert trimesh.Trimesh(mv, kept, process=False).is_watertight


@pytest.mark.parametrize("method", [zipfile.ZIP_DEFLATED, zipfile.ZIP_STORED, zipfile.ZIP_BZIP2])
def test_zip_dates_fixed_with_the_entries_as_they_are(method):
    """zip_with_fixed_dates writes new headers around each entry's own compressed bytes (deflated or
    stored; other methods are recompressed): the same contents, fixed dates, no extra fields, and the
    same bytes whenever it is applied again."""
    buf = io.BytesIO()
    contents = {"3D/3dmodel.model": b"<model>" + b"1 2 3 " * 5000 + b"</model>", "[Content_Types].xml": b"<Types/>",
                "_rels/.rels": b""}
    with zipfile.ZipFile(buf, "w") as archive:
        for name, data in contents.items():
            info = zipfile.ZipInfo(name, date_time=(2030, 1, 2, 3, 4, 6))
            info.compress_type, info.extra = method, b"\x55\x54\x05\x00\x01\x00\x00\x00\x00"
            archive.writestr(info, data)
    fixed = zip_with_fixed_dates(buf.getvalue())
    with zipfile.ZipFile(io.BytesIO(fixed)) as archive:
        assert archive.testzip() is None
        assert {i.filename: archive.read(i) for i in archive.infolist()} == contents
        assert all(i.date_time == (2021, 3, 1, 0, 0, 0) and i.extra == b"" for i in archive.infolist())
        kinds = {i.compress_type for i in archive.infolist()}
    assert kinds == ({zipfile.ZIP_DEFLATED} if method == zipfile.ZIP_BZIP2 else {method})
    assert zip_with_fixed_dates(fixed) == fixed
