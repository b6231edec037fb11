"""B-rep builder: validity, one solid, volume against the mesh union, clean-up."""

import os
from dataclasses import astuple
from pathlib import Path

import numpy as np
import pytest
from OCP.BRep import BRep_Builder
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeSolid
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox
from OCP.gp import gp_Pnt
from OCP.TopAbs import TopAbs_FACE, TopAbs_VERTEX
from OCP.TopExp import TopExp_Explorer
from OCP.TopoDS import TopoDS, TopoDS_Shell

from splintcad.brep.bars import DEFAULT_NODE_RADIUS_FACTOR, prepare_bars
from splintcad.brep.mesh_check import mesh_union
from splintcad.brep.occ import compound, solids_of, subshapes
from splintcad.brep.solid import build_solid
from splintcad.brep.workers import check_valid
from splintcad.lattice.lattice import Lattice, read_lattice
from splintcad.synthetic import cylinder_lattice

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def cylinder_patch(nu: int = 5, nv: int = 4, spacing: float = 13.0, radius: float = 40.0) -> Lattice:
    """A triangulated patch of a cylinder (staggered rows), edges about ``spacing`` mm."""
    return cylinder_lattice(nu, nv, spacing, radius)


@pytest.fixture(scope="module")
def small():
    lattice = cylinder_patch()
    return lattice, build_solid(lattice)


def test_small_lattice_is_one_valid_solid(small):
    lattice, res = small
    assert res.valid and res.solids == 1
    assert res.part.label == "splint"
    assert res.part.is_valid
    assert len(res.part.solids()) == 1
    assert abs(res.volume_error) < 0.01
    assert res.part.volume == pytest.approx(res.volume_mm3, rel=1e-6)
    assert res.bars.summary()["dropped_edges"] == 0


def test_volume_matches_independent_mesh_union(small):
    lattice, res = small
    mesh = mesh_union(lattice)
    assert mesh.is_watertight
    assert res.volume_mm3 == pytest.approx(mesh.volume, rel=0.01)


def test_deterministic(small):
    lattice, res = small
    again = build_solid(lattice, workers=1)
    assert again.volume_mm3 == pytest.approx(res.volume_mm3, rel=1e-9)
    assert len(again.part.faces()) == len(res.part.faces())


def test_per_edge_radius_thicker_rim():
    lattice = cylinder_patch(4, 3)
    e = lattice.edges
    rim = np.isin(e, lattice.boundary_vertices).all(axis=1)
    radius = np.where(rim, 2.5, 2.0)
    res = build_solid(lattice, bar_radius_mm=radius)
    thin = build_solid(lattice)
    assert res.solids == 1 and abs(res.volume_error) < 0.01
    assert res.volume_mm3 > thin.volume_mm3
    # Default spheres follow the thickest bar at each node.
    assert res.bars.node_radius.max() == pytest.approx(DEFAULT_NODE_RADIUS_FACTOR * 2.5)


def test_short_edges_and_coincident_nodes_are_merged_and_reported():
    base = cylinder_patch(4, 3)
    v = base.vertices.copy()
    v[1] = v[0] + (v[1] - v[0]) * (3.0 / np.linalg.norm(v[1] - v[0]))  # a 3 mm edge < 4 mm diameter
    # A duplicate of vertex 5 0.01 mm away, used by one extra triangle.
    v = np.vstack([v, v[5] + [0.01, 0, 0]])
    f = np.vstack([base.faces, [[len(v) - 1, 6, 9]]])
    bars = prepare_bars(Lattice(v, f))
    groups = {tuple(g) for g in bars.merged_groups}
    assert (0, 1) in groups
    assert (5, len(v) - 1) in groups
    assert [0, 1] in bars.short_edges.tolist()
    assert bars.dropped_edges > 0
    assert np.linalg.norm(bars.nodes[:, None] - bars.nodes[None], axis=2)[np.triu_indices(len(bars.nodes), 1)].min() > 4
    assert build_solid(bars).solids == 1


def test_tangent_node_radius_is_refused():
    with pytest.raises(ValueError, match="tangent"):
        prepare_bars(cylinder_patch(3, 3), node_radius_mm=2.0)


@pytest.mark.slow
@pytest.mark.skipif(not DATA.is_dir(), reason="shared data not available")
def test_paper_draft_lattice():
    lattice = read_lattice(DATA / "wrist_draft_lattice.obj")
    res = build_solid(lattice)
    assert res.valid and res.solids == 1 and not res.attempts
    assert abs(res.volume_error) < 0.01
    # Every cluster (one has a bar neither end can carry) is built as split hub faces, no fuse.
    assert res.route["union_clusters"] == _multi_node_clusters(res.bars) > 10
    # 691 bars after merging 12 short edges of the draft (7 node groups).
    assert len(res.bars.edges) < len(lattice.edges)
    assert res.bars.merged_groups
    from splintcad.export import weight_g
    assert 100 < weight_g(res.volume_mm3) < 125


def straight_through_node() -> Lattice:
    """Four nodes of the built-in example's pipeline lattice (radius 2): bars A-C
    and C-B run straight through node C (0.25 degrees off collinear), C-D crosses
    them. With centre-to-centre bars the end disks of A-C and C-B both lie at C,
    nearly coincident, and OCCT's fuse of the three bars and C's sphere came out
    345 mm3 instead of 485 mm3 (the example's leaf lost 31 %, every retry failed)."""
    c = [27.8157, 4.465, -32.1381]
    a = [16.1933, 0.1512, -27.9217]
    b = [39.5745, 8.7695, -36.4048]
    d = [29.4514, 17.6693, -33.9136]
    return Lattice(np.array([a, c, b, d]), np.array([[0, 1, 3], [1, 2, 3]]))


def test_collinear_bars_through_a_node_fuse_whole():
    from splintcad.brep.bars import make_primitives
    from splintcad.brep.mesh_check import VOLUME_TOLERANCE, check_against_mesh
    from splintcad.brep.occ import fuse

    bars = prepare_bars(straight_through_node())
    node_c = int(np.argmin(np.linalg.norm(bars.nodes - [27.8157, 4.465, -32.1381], axis=1)))
    at_c = np.nonzero((bars.edges == node_c).any(axis=1))[0]
    assert len(at_c) == 3
    # The failing leaf's configuration: the three bars at C and C's sphere in one fuse.
    shape = fuse(make_primitives(bars, at_c, np.array([node_c])))
    vol, mv, solids = check_against_mesh(shape, bars, at_c, np.array([node_c]), VOLUME_TOLERANCE)
    assert solids == 1 and vol == pytest.approx(mv, rel=0.01)
    # The whole lattice in one leaf, first attempt.
    res = build_solid(bars, leaf_size=16, workers=1)
    assert res.valid and res.solids == 1 and not res.attempts
    assert abs(res.volume_error) < 0.01


def test_bar_ends_stay_inside_node_spheres():
    from splintcad.brep.bars import bar_segments

    lattice = cylinder_patch(4, 3)
    bars = prepare_bars(lattice, bar_radius_mm=np.linspace(1.8, 2.4, len(lattice.edges)))
    idx = np.arange(len(bars.edges))
    p, d, length = bar_segments(bars, idx)
    r = bars.bar_radius
    for end, node in ((p, bars.edges[:, 0]), (p + length[:, None] * d, bars.edges[:, 1])):
        off = np.linalg.norm(end - bars.nodes[node], axis=1)
        assert np.all(off > 0.1)  # not at the node centre
        assert np.all(np.sqrt(off ** 2 + r ** 2) < bars.node_radius[node] - 0.05)  # disk rim inside the sphere


def test_bar_fuses_with_its_sphere_whatever_the_seam():
    """A short bar of the wrist draft lattice and its end node's sphere: with
    OCCT's default sphere frame (pole +z, seam towards +x) the trimmed bar did
    not fuse with the sphere at all (two solids, 111 mm3 instead of 101)."""
    from splintcad.brep.bars import BarSet, make_primitives
    from splintcad.brep.mesh_check import VOLUME_TOLERANCE, check_against_mesh
    from splintcad.brep.occ import fuse

    p = [-77.56645203, -28.59286499, 45.76350021]
    q = [-73.31567383, -30.08810425, 42.35659027]
    bars = BarSet(np.array([p, q]), np.array([[0, 1]]), np.array([2.0]), np.array([2.5, 2.5]), ((0,), (1,)))
    shape = fuse(make_primitives(bars, np.array([0]), np.array([1])))
    vol, mv, solids = check_against_mesh(shape, bars, np.array([0]), np.array([1]), VOLUME_TOLERANCE)
    assert solids == 1 and vol == pytest.approx(mv, rel=0.01)


# --------------------------------------------------------------------------
# node hubs (splintcad.brep.hubs)
# --------------------------------------------------------------------------
def test_hubs_and_tree_build_the_same_solid():
    lattice = cylinder_patch(4, 3)
    hubs = build_solid(lattice, method="hubs", workers=1)
    tree = build_solid(lattice, method="tree", workers=1)
    assert hubs.method.startswith("node hubs") and tree.method.startswith("bisection-tree")
    assert not hubs.attempts
    assert hubs.valid and hubs.solids == 1 and hubs.part.is_valid
    assert abs(hubs.volume_error) < 0.01
    assert hubs.volume_mm3 == pytest.approx(tree.volume_mm3, rel=1e-4)


def test_two_separate_lattices_are_two_solids():
    """Two patches far apart: the sewn hubs make two solids, each the right way out, and the volume
    summed from the hubs' faces is the two solids' integrated volume."""
    a = cylinder_patch(4, 3)
    both = Lattice(np.vstack([a.vertices, a.vertices + [200.0, 0.0, 0.0]]),
                   np.vstack([a.faces, a.faces + len(a.vertices)]))
    res = build_solid(both, method="hubs", workers=1)
    one = build_solid(a, method="hubs", workers=1)
    assert res.solids == 2 and res.part.is_valid and not res.attempts
    volumes = [s.volume for s in res.part.solids()]
    assert volumes == pytest.approx([one.volume_mm3] * 2, rel=1e-6)
    assert res.volume_mm3 == pytest.approx(sum(volumes), rel=1e-6)


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match="method"):
        build_solid(cylinder_patch(3, 2), method="magic")


def _disk_clearance(bars, cut, tilt=None):
    """Per cut bar: smallest gap (mm) between its cut disk (tilted by ``tilt``: its rim at angle u
    is s cos u + t sin u further along the bar) and the other bars / spheres at its two nodes."""
    from splintcad.brep.hub_plan import bar_frames

    d, seam, length = bar_frames(bars)
    ang = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    gaps = []
    for k in np.nonzero(~np.isnan(cut))[0]:
        i, j = bars.edges[k]
        centre = bars.nodes[i] + cut[k] * d[k]
        other = np.cross(d[k], seam[k])
        rise = 0.0 if tilt is None else tilt[k, 0] * np.cos(ang) + tilt[k, 1] * np.sin(ang)
        rim = centre + bars.bar_radius[k] * (np.cos(ang)[:, None] * seam[k] + np.sin(ang)[:, None] * other) \
            + np.multiply.outer(rise, d[k])
        disk = np.vstack([centre, rim, 0.5 * (centre + rim)])
        gap = np.inf
        for v in (i, j):
            gap = min(gap, np.linalg.norm(disk - bars.nodes[v], axis=1).min() - bars.node_radius[v])
            for m in np.nonzero((bars.edges == v).any(axis=1))[0]:
                if m == k:
                    continue
                a, b = bars.nodes[bars.edges[m]]
                t = np.clip((disk - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
                dist = np.linalg.norm(disk - (a + t[:, None] * (b - a)), axis=1).min()
                gap = min(gap, dist - bars.bar_radius[m])
        gaps.append(gap)
    return np.array(gaps)


def test_cut_disks_are_clear_of_their_neighbours():
    from splintcad.brep.hub_plan import CLEARANCE_MM, plan_cuts

    # A tight lattice (9 mm struts, some bars at small angles) and a near-regular one.
    for lattice in (cylinder_patch(5, 4, spacing=9.0, radius=20.0), cylinder_patch(5, 4)):
        bars = prepare_bars(lattice)
        cut = plan_cuts(bars)
        assert (~np.isnan(cut)).sum() > len(cut) // 2
        assert _disk_clearance(bars, cut).min() > 0.5 * CLEARANCE_MM


def test_segment_distance_matches_brute_force():
    from splintcad.brep.hub_plan import segment_distance

    rng = np.random.default_rng(0)
    p1, q1, p2, q2 = (rng.normal(size=(400, 3)) for _ in range(4))
    q1[:40], q2[20:60] = p1[:40], p2[20:60]  # points against segments, and against points
    q2[80:100] = p2[80:100] + 0.3 * (q1[80:100] - p1[80:100])  # parallel segments
    got = segment_distance(p1, q1, p2, q2)
    t = np.linspace(0.0, 1.0, 401)
    a = p1[:, None] + t[None, :, None] * (q1 - p1)[:, None]
    b = p2[:, None] + t[None, :, None] * (q2 - p2)[:, None]
    brute = np.array([np.linalg.norm(a[k][:, None] - b[k][None], axis=2).min() for k in range(len(p1))])
    assert (got <= brute + 1e-12).all() and (brute - got).max() < 2e-2


def test_clusters_join_only_bars_that_come_within_the_clearance():
    """Two bars crossing at right angles, one above the other: 0.3 mm apart they stay separate hubs
    (the sampled test, margin r/4, used to join them); 0.02 mm apart, crossing where both are cut,
    all four pieces touch and the four nodes are one cluster."""
    from splintcad.brep.bars import BarSet
    from splintcad.brep.hub_plan import plan_clusters, plan_cuts

    r = 2.0
    for gap, clusters in ((0.3, 4), (0.02, 1)):
        z = 2 * r + gap  # between the axes
        nodes = np.array([[0.0, 0, 0], [10.0, 0, 0], [5.0, -5, z], [5.0, 5, z]])
        bars = BarSet(nodes, np.array([[0, 1], [2, 3]]), np.full(2, r), np.full(4, 1.25 * r),
                      tuple((i,) for i in range(4)))
        assert len(set(plan_clusters(bars, plan_cuts(bars)).tolist())) == clusters


def _jittered_patch(seed: int = 4, spacing: float = 9.0) -> Lattice:
    """A 9 mm patch with its nodes moved at random (sd 1.35 mm): short, skewed bars."""
    base = cylinder_patch(5, 4, spacing=spacing, radius=20.0)
    rng = np.random.default_rng(seed)
    return Lattice(base.vertices + rng.normal(scale=0.15 * spacing, size=base.vertices.shape), base.faces)


def test_tilted_cuts_are_clear_of_their_neighbours():
    """Bars of a jittered patch with no clear perpendicular disk: those given a tilted cut have it
    clear of the other bars and spheres at both nodes (checked on the disk's points, not the
    envelopes the planner used), and their nodes no longer need fusing together. The patch
    (clusters and tilted cuts) builds into one valid solid, first time."""
    from splintcad.brep.hub_plan import CLEARANCE_MM, plan_clusters, plan_cuts, plan_tilted_cuts

    bars = prepare_bars(_jittered_patch())
    cut = plan_cuts(bars)
    tilted, tilt = plan_tilted_cuts(bars, cut)
    new = np.isnan(cut) & ~np.isnan(tilted)
    assert new.sum() >= 1 and (np.hypot(tilt[new, 0], tilt[new, 1]) > 0).all()
    assert (tilt[~new] == 0).all() and np.array_equal(tilted[~np.isnan(cut)], cut[~np.isnan(cut)])
    only = np.where(new, tilted, np.nan)
    assert _disk_clearance(bars, only, tilt).min() > 0.5 * CLEARANCE_MM
    before, after = np.bincount(plan_clusters(bars, cut)), np.bincount(plan_clusters(bars, tilted, tilt=tilt))
    assert after[after > 1].sum() < before[before > 1].sum()
    res = build_solid(bars, method="hubs")
    assert res.valid and res.solids == 1 and res.part.is_valid and not res.attempts
    assert res.route["tilted_cuts"] == new.sum() and res.route["cluster_nodes"] == after[after > 1].sum()
    assert res.route["union_clusters"] == (after > 1).sum()  # tilted pieces end at their planes there too
    assert abs(res.volume_error) < 0.002


def test_a_cluster_with_bare_spheres_and_a_loose_bar_is_built_from_split_faces():
    """A jittered 5 mm patch: one cluster of 16 nodes, two of them left a bare sphere (their
    neighbours carry all their bars) and one bar neither end can carry. Its split hub faces give
    the volume of its hubs closed and fused, and the patch builds into one valid solid first time."""
    from splintcad.brep import hubs, occ, workers
    from splintcad.brep.hub_plan import plan_clusters, plan_cuts, plan_tilted_cuts
    from splintcad.brep.hubs import LOOSE

    bars = prepare_bars(_jittered_patch(seed=3, spacing=5.0))
    workers.install_bars(bars)
    cut, tilt = plan_tilted_cuts(bars, plan_cuts(bars))
    label = plan_clusters(bars, cut, tilt=tilt)
    nodes = np.nonzero(label == np.argmax(np.bincount(label)))[0]
    owner = hubs._owners(bars, nodes)
    bare = [v for v in nodes.tolist() if not len(hubs._hub_bars(bars, v, cut, owner, tilt)[0])]
    assert len(nodes) > 10 and bare and (owner == LOOSE).any()
    text, vol, mesh_vol, direct, _, way = astuple(hubs.run_cluster(hubs.ClusterJob(nodes, cut, True, tilt)))[:6]
    fused = occ.fuse(hubs._cluster_solids(bars, nodes, cut, tilt)[0])  # the hubs closed and fused
    assert (way, direct) == ("faces", len(nodes))
    assert vol == pytest.approx(occ.volume_and_centre(fused)[0], rel=1e-6)
    assert vol == pytest.approx(mesh_vol, rel=2e-3)
    res = build_solid(bars, method="hubs")
    assert res.valid and res.solids == 1 and not res.attempts and res.route["union_clusters"] >= 1
    assert abs(res.volume_error) < 0.002


@pytest.mark.slow
@pytest.mark.skipif(not (DATA / "wrist_draft_lattice.obj").is_file(), reason="needs ../shared/data")
def test_hubs_build_the_faithful_wrist_lattice():
    """The paper's draft after faithful optimisation: thin triangles and 4-5 mm struts
    near the thumb. The bisection tree broke on it (7-14 solids in all three
    attempts); the hubs give one valid solid matching the mesh union."""
    from splintcad.lattice.optimize import optimize

    lattice = optimize(read_lattice(DATA / "wrist_draft_lattice.obj"), mode="faithful").lattice
    res = build_solid(lattice, method="hubs")
    assert res.valid and res.solids == 1 and res.part.is_valid and not res.attempts
    assert abs(res.volume_error) < 0.01
    assert res.route["tilted_cuts"] > 20 and res.route["cluster_nodes"] < 40  # 49 without tilted cuts
    assert res.route["union_clusters"] == _multi_node_clusters(res.bars) > 3


def _multi_node_clusters(bars) -> int:
    """How many clusters of more than one node the hubs route plans for ``bars``."""
    from splintcad.brep.hub_plan import plan_clusters, plan_cuts, plan_tilted_cuts

    cut, tilt = plan_tilted_cuts(bars, plan_cuts(bars))
    sizes = np.bincount(plan_clusters(bars, cut, tilt=tilt))
    return int((sizes > 1).sum())


def _boxes(n: int, broken: int | None = None, open_shell: int | None = None):
    """A compound of n unit boxes side by side (mm); box ``broken`` with a vertex moved 0.5 mm off its
    edges, box ``open_shell`` without its top face."""
    solids, builder = [], BRep_Builder()
    for i in range(n):
        box = BRepPrimAPI_MakeBox(gp_Pnt(2.0 * i, 0.0, 0.0), 1.0, 1.0, 1.0).Solid()
        if i == broken:
            v = TopoDS.Vertex_s(TopExp_Explorer(box, TopAbs_VERTEX).Current())
            builder.UpdateVertex(v, gp_Pnt(2.0 * i - 0.5, -0.5, -0.5), 1e-7)
        if i == open_shell:
            shell = TopoDS_Shell()
            builder.MakeShell(shell)
            for f in subshapes(box, TopAbs_FACE)[:-1]:
                builder.Add(shell, f)
            box = BRepBuilderAPI_MakeSolid(shell).Solid()
        solids.append(box)
    return compound(solids)


@pytest.mark.parametrize("case", [{}, {"broken": 0}, {"broken": 5}, {"open_shell": 3}])
def test_validity_checked_in_parts_is_brepchecks_verdict(case):
    """``check_valid`` deals the faces to worker processes and checks shells and solids itself: its
    verdict is BRepCheck_Analyzer's on the whole, wherever the fault lies (a run of faces checked
    here or in a worker, a shell that is not closed)."""
    shape = _boxes(6, **case)
    want = bool(BRepCheck_Analyzer(shape, True).IsValid())
    assert want == (not case)
    for workers in (1, 2, 3):
        assert check_valid(shape, workers) == want
    assert check_valid(solids_of(shape)[0], 2) == bool(BRepCheck_Analyzer(solids_of(shape)[0], True).IsValid())


def test_a_failed_check_ends_the_worker_still_computing_the_mesh_union(monkeypatch):
    """The hubs route leaves the final check's mesh union running in a worker while the solid is
    checked: when the check refuses the solid, that worker is ended, not waited for, and no
    process outlives the build."""
    import multiprocessing

    from splintcad.brep import solid as solid_module
    from splintcad.errors import StageError

    monkeypatch.setattr(solid_module, "check_valid", lambda shape, workers=1: False)
    with pytest.raises(StageError, match="not valid"):
        build_solid(cylinder_patch(3, 3), method="hubs", workers=2)
    assert multiprocessing.active_children() == []


def test_the_mesh_union_computed_by_a_worker_is_the_one_computed_here(small):
    """The pending mesh union (a worker's, queued behind the hubs) is the same as this process's."""
    from splintcad.brep.workers import PendingMesh, install_bars, mesh_union_volume, worker_pool

    lattice, res = small
    bars = res.bars
    install_bars(bars)
    here = mesh_union_volume()
    assert PendingMesh(worker_pool(bars, 2)).result() == here == PendingMesh(None).result()
    assert res.mesh_volume_mm3 == here[0]


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs sched_setaffinity (Linux)")
def test_one_core_keeps_the_process_to_one_core_and_gives_the_others_back():
    """The mesh union runs on one core (so manifold3d's thread pool takes one thread), and the
    process gets all its cores back afterwards, also when the block raises."""
    from splintcad.brep.workers import one_core

    cores = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {min(cores)})
    except OSError:
        pytest.skip("this process may not be pinned here (one_core then runs the block as it is)")
    finally:
        os.sched_setaffinity(0, cores)
    with one_core():
        inside = os.sched_getaffinity(0)
    assert len(inside) == 1 and inside <= cores
    with pytest.raises(RuntimeError), one_core():
        raise RuntimeError("boom")
    assert os.sched_getaffinity(0) == cores
