"""Boolean-free node hubs (splintcad.brep.hub_faces): each hub against OCCT's fuse of the same primitives."""

from dataclasses import astuple

import numpy as np
import pytest
from OCP.TopAbs import TopAbs_FACE

from splintcad.brep import hub_plan, hubs, mesh_check, occ, workers
from splintcad.brep.bars import BarSet, prepare_bars
from splintcad.brep.hub_faces import (
    FIT_ERROR_MM,
    MAX_SPAN_SPLITS,
    NotDirect,
    _Curve,
    _fit,
    _fit_occt,
    _pieces,
    _sphere_frame,
    _Surface,
)
from splintcad.brep.solid import build_solid
from splintcad.synthetic import cylinder_lattice


def _closed_hub(bars, node, cut):
    """The directly built hub closed with planar disks on its cut circles (shared edges, no sewing)."""
    return hubs._hub_solid(*hubs._direct_hub(bars, node, cut))


def _check_face_volumes(bars, node, cut, tilt=None):
    """The closed-form volumes of a hub's faces (bars' and sphere's) are what OCCT integrates for
    them (to 1e-9)."""
    from OCP.BRepGProp import BRepGProp_Domain, BRepGProp_Face, BRepGProp_Vinert
    from OCP.gp import gp_Pnt

    faces, _, sign, volumes = hubs._direct_hub(bars, node, cut, tilt=tilt, volumes=True)
    fine = [BRepGProp_Vinert(BRepGProp_Face(f, True), BRepGProp_Domain(f), gp_Pnt(0, 0, 0), 1e-9).Mass()
            for f in faces]
    assert len(volumes) == len(faces) > len(sign)
    assert volumes == pytest.approx(fine, rel=1e-7, abs=1e-5), node


@pytest.fixture(scope="module")
def patch():
    bars = prepare_bars(cylinder_lattice(6, 4, 13.0, 40.0))
    cut = hub_plan.plan_cuts(bars)
    assert not np.isnan(cut).any()
    workers.install_bars(bars)  # run_cluster (the boolean hub) reads the bars from here
    return bars, cut


def test_every_hub_matches_the_fused_hub(patch):
    """Closed with its cut disks, every direct hub is one valid solid with the fused hub's volume,
    corner nodes (whose sphere seam must cross a face) included."""
    bars, cut = patch
    through_face = 0
    for node in range(len(bars.nodes)):
        body = _closed_hub(bars, node, cut)
        vol = occ.volume_and_centre(body)[0]
        fused_vol = hubs.run_cluster(hubs.ClusterJob(np.array([node]), cut, False, None)).volume_mm3
        assert occ.is_valid(body), node
        assert vol == pytest.approx(fused_vol, rel=1e-6), node
        ks = np.nonzero((bars.edges == node).any(axis=1))[0]
        sign = np.where(bars.edges[ks, 0] == node, 1.0, -1.0)
        a = sign[:, None] * hubs._geometry(bars)["d"][ks]
        r, big_r = bars.bar_radius[ks[0]], bars.node_radius[node]
        through = not _sphere_frame(a, np.sqrt(big_r ** 2 - r ** 2) / big_r)[1]
        through_face += through
        if through or node % 4 == 0:  # the corners (seam and pole edges in a face) and some others
            _check_face_volumes(bars, node, cut)
    assert through_face >= 2  # the corners of the patch


def test_envelope_of_two_bars_is_closed_form():
    """Two bars 60 deg apart, R = 1.25 r: bar 1's ellipse rises above the sphere circle
    (c = r cot 30 deg > h = 0.75 r) between u_j -/+ acos(h / c)."""
    r, h = 2.0, 1.5
    c = r / np.tan(np.radians(30.0))
    pieces = _pieces(h, np.array([0.0, c]), np.array([0.0, 2.0]), np.array([]))  # no bump on itself
    assert [p[2] for p in pieces] == [-1, 1, -1]
    assert pieces[1][0] == pytest.approx(2.0 - np.arccos(h / c))
    assert pieces[1][1] == pytest.approx(2.0 + np.arccos(h / c))
    assert pieces[0][0] == 0.0 and pieces[-1][1] == pytest.approx(2 * np.pi)
    # Centred on the seam, the ellipse is split there (every bar face has a vertex at u = 0).
    pieces = _pieces(h, np.array([0.0, c]), np.array([0.0, 0.0]), np.array([]))
    assert [p[2] for p in pieces] == [1, -1, 1]


def test_pcurves_are_within_the_fit_error_on_and_between_their_samples():
    """An ellipse arc on its cylinder takes one Bezier span; a long sphere arc near the pole
    takes several, joined end to end, and OCCT's fit (the fallback) fits it too. Every pcurve
    is within FIT_ERROR_MM of the curve at 1,000 parameters (not just where the fit was checked)."""
    r, c = 2.0, 3.0
    cyl = _Surface(np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), r, sphere=False)
    ellipse = _Curve(np.zeros(3), np.array([r, 0, c]), np.array([0, r, 0]))  # on the cylinder, w = c cos t
    sph = _Surface(np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), 2.5, sphere=True)
    # A circle of the sphere passing 1 degree from its north pole: u sweeps fast there.
    tilt, alpha = np.radians(12.0), np.radians(11.0)
    n, e1 = np.array([np.sin(tilt), 0, np.cos(tilt)]), np.array([np.cos(tilt), 0, -np.sin(tilt)])
    near_pole = _Curve(2.5 * np.cos(alpha) * n, 2.5 * np.sin(alpha) * e1, 2.5 * np.sin(alpha) * np.cross(n, e1))
    cases = [(_fit, ellipse, cyl, (-1.2, 1.4)), (_fit, near_pole, sph, (2.2, 4.0)),
             (_fit_occt, near_pole, sph, (2.2, 4.0))]
    for fit, curve, surf, (t0, t1) in cases:
        pc, uv = fit(curve, t0, t1, surf, -np.pi)
        t = np.linspace(t0, t1, 1000)
        got = np.array([(p.X(), p.Y()) for p in map(pc.Value, t.tolist())])
        want = surf.uv(curve(t), got[0, 0] - 1e-6)
        scale = np.array([surf.radius, surf.radius if surf.sphere else 1.0])
        assert (np.abs(got - want) * scale).max() <= FIT_ERROR_MM
        assert np.abs(uv[[0, -1]] - want[[0, -1]]).max() < 1e-9  # the samples run end to end
        if fit is _fit:
            assert pc.Degree() == 8
            mults = [pc.Multiplicity(i) for i in range(1, pc.NbKnots() + 1)]
            assert mults[0] == mults[-1] == 9 and set(mults[1:-1]) <= {8}
    assert _fit(ellipse, -1.2, 1.4, cyl, -np.pi)[0].NbKnots() == 2
    assert 2 < _fit(near_pole, 2.2, 4.0, sph, -np.pi)[0].NbKnots() <= 2 ** MAX_SPAN_SPLITS + 1


@pytest.mark.parametrize("ratio", [0.6, 0.8, 1.25, 1.6])
def test_hubs_with_bars_of_different_radii_are_built_directly(ratio):
    """Every fifth bar ``ratio`` x as thick as the others (as a rim band is): each node where radii
    differ is built directly (its bar-bar curves quartics), closed with its cut disks one valid
    solid with the volume of OCCT's fuse of its primitives; the whole lattice needs no fuse and
    matches the mesh union."""
    lattice = cylinder_lattice(4, 3, 13.0, 40.0)
    radius = np.full(len(lattice.edges), 2.0)
    radius[::5] = 2.0 * ratio
    bars = prepare_bars(lattice, radius)
    cut = hub_plan.plan_cuts(bars)
    workers.install_bars(bars)
    mixed = [v for v in range(len(bars.nodes)) if np.ptp(bars.bar_radius[(bars.edges == v).any(axis=1)]) > 0]
    assert len(mixed) >= 6
    for node in mixed[::2]:  # half of them against OCCT's fuse (CI time); the whole solid is checked below
        body = _closed_hub(bars, node, cut)
        fused_vol = hubs.run_cluster(hubs.ClusterJob(np.array([node]), cut, False, None)).volume_mm3
        assert occ.is_valid(body), node
        assert occ.volume_and_centre(body)[0] == pytest.approx(fused_vol, rel=1e-6), node
        _check_face_volumes(bars, node, cut)
    res = build_solid(bars, method="hubs", workers=1)
    assert res.valid and res.solids == 1 and not res.attempts
    assert res.route["direct_hubs"] == len(bars.nodes)
    assert abs(res.volume_error) < mesh_check.VOLUME_TOLERANCE


def test_a_thin_bar_whose_patch_on_a_thick_one_leaves_the_sphere_is_left_to_the_fuse():
    """A bar a third as thick as its neighbour, 20 degrees from it: where it enters the thick bar's
    cylinder (a closed patch) lies outside the node sphere, so the thick bar's face would have a hole
    there. hub_faces refuses the node and the fuse builds it."""
    c20, s20 = np.cos(np.radians(20.0)), np.sin(np.radians(20.0))
    nodes = np.array([[0.0, 0, 0], [20.0, 0, 0], [20 * c20, 20 * s20, 0], [-14.0, -14.0, 0]])
    edges = np.array([[0, 1], [0, 2], [0, 3]])
    bars = BarSet(nodes, edges, np.array([3.0, 1.0, 3.0]), np.array([3.75, 3.75, 1.25, 3.75]),
                  tuple((i,) for i in range(4)))
    cut = hub_plan.plan_cuts(bars)
    assert not np.isnan(cut).any()
    with pytest.raises(NotDirect, match="patch"):
        hubs._direct_hub(bars, 0, cut)
    res = build_solid(bars, method="hubs", workers=1)
    assert res.valid and res.solids == 1 and not res.attempts
    assert res.route["direct_hubs"] == len(bars.nodes) - 1
    assert abs(res.volume_error) < mesh_check.VOLUME_TOLERANCE


def test_direct_hubs_are_deterministic():
    lattice = cylinder_lattice(4, 3, 13.0, 40.0)
    one = build_solid(lattice, method="hubs", workers=1)
    two = build_solid(lattice, method="hubs", workers=1)
    pooled = build_solid(lattice, method="hubs", workers=2)  # hubs passed between processes as binary BRep
    assert "built directly" in one.method and one.route["direct_hubs"] == len(one.bars.nodes)
    assert occ.to_brep(one.part.wrapped) == occ.to_brep(two.part.wrapped) == occ.to_brep(pooled.part.wrapped)
    # Binary BRep keeps every double (reading re-normalises directions, in the last bits).
    back = occ.from_binary(occ.to_binary(one.part.wrapped))
    assert len(occ.subshapes(back, TopAbs_FACE)) == len(one.part.faces()) and occ.is_valid(back)
    assert occ.volume_and_centre(back)[0] == pytest.approx(occ.volume_and_centre(one.part.wrapped)[0], rel=1e-12)


def test_hubs_built_side_by_side_are_the_hubs_built_one_by_one(patch):
    """many_hub_faces fits the pcurves of several hubs in common passes: every hub comes out with the
    same faces (BRep bytes) and face volumes as built alone, and a hub refused amid them (here a
    node sphere no larger than its bars) is refused alone."""
    from splintcad.brep.hub_faces import many_hub_faces

    bars, cut = patch
    nodes = list(range(len(bars.nodes)))
    args = [hubs._direct_hub_args(bars, v, cut) for v in nodes]
    broken = list(args[3])
    broken[1] = float(np.max(broken[2]))  # R = r: refused
    args[3] = tuple(broken)
    together = many_hub_faces(args, volumes=True)
    assert isinstance(together[3], NotDirect)
    for v in nodes:
        if v == 3:
            continue
        faces, _, _, volumes = hubs._direct_hub(bars, v, cut, volumes=True)
        assert occ.to_binary(occ.compound(together[v][0])) == occ.to_binary(occ.compound(faces)), v
        assert np.array_equal(together[v][2], volumes), v


@pytest.fixture
def tight():
    """A lattice too tight to cut (6 mm struts, r = 2 mm), its bars known to run_cluster: (bars, cuts, all nodes)."""
    bars = prepare_bars(cylinder_lattice(4, 3, 6.0, 20.0))
    workers.install_bars(bars)
    return bars, hub_plan.plan_cuts(bars), np.arange(len(bars.nodes))


def _no_union(*args):
    raise NotDirect("the split hub faces are not wanted here")


def test_a_tight_cluster_is_built_from_its_hubs_faces(tight):
    """The tight lattice is one cluster, each bar carried whole by one end. Its directly built hubs'
    faces, split where they cross and kept outside the other hubs, close into one valid solid with
    the volume of the fuse of its primitives; the same BRep text every time."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeSolid, BRepBuilderAPI_Sewing
    from OCP.TopAbs import TopAbs_FACE, TopAbs_SHELL

    bars, cut, nodes = tight
    label = hub_plan.plan_clusters(bars, cut)
    assert np.isnan(cut).all() and (label == 0).all()
    owner = hubs._owners(bars, nodes)
    assert (owner >= 0).all()  # every bar carried by one of its ends
    text, vol, mesh_vol, direct, contribution, way = astuple(hubs.run_cluster(hubs.ClusterJob(nodes, cut, True, None)))[:6]
    _, fused_vol, _, none, _, fused_way = astuple(hubs.run_cluster(hubs.ClusterJob(nodes, cut, False, None)))[:6]
    assert (way, fused_way, direct, none) == ("faces", "batched", len(nodes), 0)
    assert vol == contribution  # no bar leaves the cluster: no cut disks
    assert vol == pytest.approx(fused_vol, rel=1e-6) and vol == pytest.approx(mesh_vol, rel=1e-3)
    sew = BRepBuilderAPI_Sewing(hubs.SEW_TOLERANCE_MM)
    for f in occ.subshapes(occ.from_binary(text), TopAbs_FACE):
        sew.Add(f)
    sew.Perform()
    assert sew.NbFreeEdges() == 0 and sew.NbMultipleEdges() == 0
    shells = occ.subshapes(sew.SewedShape(), TopAbs_SHELL)
    closed = BRepBuilderAPI_MakeSolid(shells[0]).Solid()
    assert len(shells) == 1 and occ.is_valid(closed)
    assert abs(occ.volume_and_centre(closed)[0]) == pytest.approx(vol, rel=1e-6)
    assert hubs.run_cluster(hubs.ClusterJob(nodes, cut, True, None)).brep == text  # deterministic


def test_a_tight_cluster_with_bars_of_different_radii_is_built_from_its_hubs_faces():
    """Every fourth bar of the tight lattice thicker: its direct hubs' faces still split and close
    into the cluster, the volume of the mesh union of its primitives."""
    lattice = cylinder_lattice(4, 3, 6.0, 20.0)
    radius = np.full(len(lattice.edges), 2.0)
    radius[::4] = 2.4
    bars = prepare_bars(lattice, radius)
    workers.install_bars(bars)
    nodes = np.arange(len(bars.nodes))
    res = hubs.run_cluster(hubs.ClusterJob(nodes, hub_plan.plan_cuts(bars), True, None))
    assert res.way == "faces" and res.direct_hubs == len(nodes)
    assert res.volume_mm3 == pytest.approx(res.mesh_volume_mm3, rel=1e-3)


def test_a_tight_cluster_is_fused_from_direct_hubs(tight, monkeypatch):
    """Without the split faces, the cluster's directly built hubs are fused: the same valid solid as
    the fuse of its primitives."""
    bars, cut, nodes = tight
    monkeypatch.setattr(hubs, "_cluster_union", _no_union)
    text, vol, mesh_vol, direct, _, way = astuple(hubs.run_cluster(hubs.ClusterJob(nodes, cut, True, None)))[:6]
    _, fused_vol, _, none, _, _ = astuple(hubs.run_cluster(hubs.ClusterJob(nodes, cut, False, None)))[:6]
    assert way == "from_hubs" and none == 0 and direct == len(nodes)
    shape = occ.from_binary(text)
    assert occ.is_valid(shape) and len(occ.solids_of(shape)) == 1
    assert vol == pytest.approx(fused_vol, rel=1e-6)
    assert vol == pytest.approx(mesh_vol, rel=1e-3)


def test_a_cluster_whose_split_faces_are_wrong_is_fused(tight, monkeypatch):
    """The split faces are checked: with a hub left out, the kept faces no longer close (or the
    volume misses), and the cluster is fused from its hubs instead."""
    _, cut, nodes = tight
    real = hubs.union_faces
    monkeypatch.setattr(hubs, "union_faces", lambda hub_list, cut_edges: real(hub_list[1:], cut_edges))
    *_, way = astuple(hubs.run_cluster(hubs.ClusterJob(nodes, cut, True, None)))[:6]
    assert way == "from_hubs"


def test_a_cluster_whose_hub_fuse_is_wrong_is_fused_from_primitives(tight, monkeypatch):
    """The hub fuse of a cluster is checked like any fuse: a wrong one (a hub missing) is caught
    by the volume check and the cluster is fused again from its primitives."""
    _, cut, nodes = tight
    real = hubs._cluster_solids

    def one_hub_left_out(*args):
        solids, direct = real(*args)
        return solids[1:], direct

    monkeypatch.setattr(hubs, "_cluster_union", _no_union)
    monkeypatch.setattr(hubs, "_cluster_solids", one_hub_left_out)
    text, vol, mesh_vol, direct, _, way = astuple(hubs.run_cluster(hubs.ClusterJob(nodes, cut, True, None)))[:6]
    assert direct == 0 and way == "batched"  # the primitives' fuse was kept
    assert vol == pytest.approx(mesh_vol, rel=1e-3)


def test_a_cluster_half_a_percent_off_the_mesh_union_is_refused(tight, monkeypatch):
    """Valid fuses that come out short lose little (a jittered 5 mm lattice: 0.22 %), so the volume
    check allows 0.2 %: with the mesh union 0.5 % larger than the B-rep, every way is refused."""
    from splintcad.errors import StageError

    _, cut, nodes = tight
    real = mesh_check.mesh_of_segments
    monkeypatch.setattr(hubs, "mesh_of_segments", lambda *a: real(*a).scale([1.005 ** (1 / 3)] * 3))
    with pytest.raises(StageError, match="volume"):
        hubs.run_cluster(hubs.ClusterJob(nodes, cut, True, None))


def _z_bars(length: float = 9.0):
    """Two nodes A, B ``length`` mm apart on x. At A a bar leaves at 45 deg towards +y, at B one at 45 deg
    towards -y (a Z), and each has two bars going back (135 deg from AB, above and below). The Z's bars
    bump 4.9 mm along AB from their nodes, on opposite sides, so at 9 mm no perpendicular disk on AB
    clears both (it would need 2 x 4.9 mm plus clearance), but a tilted one does."""
    r, big_r, arm = 2.0, 2.5, 15.0
    a, b = np.zeros(3), np.array([length, 0.0, 0.0])
    c45 = np.cos(np.radians(45.0))
    out = [np.array([c45, c45, 0.0]), np.array([-c45, 0.0, c45]), np.array([-c45, 0.0, -c45])]
    nodes = np.vstack([a, b] + [a + arm * o for o in out] + [b - arm * o for o in out])
    edges = np.array([[0, 1], [0, 2], [0, 3], [0, 4], [1, 5], [1, 6], [1, 7]])
    n = len(nodes)
    return BarSet(nodes, edges, np.full(len(edges), r), np.full(n, big_r), tuple((i,) for i in range(n)))


def test_a_bar_without_a_clear_disk_is_cut_by_a_tilted_plane():
    """The Z's middle bar has no clear perpendicular cut; a tilted plane clears both envelopes, so
    no cluster is needed: both hubs are built directly, each (closed by its tilted cut face) the
    volume of the OCCT fuse of its primitives (the bar piece cut by a half-space), and the whole
    Z is one valid solid."""
    bars = _z_bars()
    cut = hub_plan.plan_cuts(bars)
    assert np.isnan(cut[0]) and not np.isnan(cut[1:]).any()
    cut, tilt = hub_plan.plan_tilted_cuts(bars, cut)
    assert not np.isnan(cut).any() and np.hypot(*tilt[0]) > 0 and (tilt[1:] == 0).all()
    assert len(set(hub_plan.plan_clusters(bars, cut, tilt=tilt).tolist())) == len(bars.nodes)  # no cluster
    workers.install_bars(bars)
    for node in range(len(bars.nodes)):
        body = hubs._hub_solid(*hubs._direct_hub(bars, node, cut, tilt=tilt))
        fused_vol = hubs.run_cluster(hubs.ClusterJob(np.array([node]), cut, False, tilt)).volume_mm3
        assert occ.is_valid(body), node
        assert occ.volume_and_centre(body)[0] == pytest.approx(fused_vol, rel=1e-6), node
        _check_face_volumes(bars, node, cut, tilt)
    res = build_solid(bars, method="hubs", workers=1)
    assert res.valid and res.solids == 1 and not res.attempts
    assert res.route["tilted_cuts"] == 1 and res.route["cluster_nodes"] == 0
    assert abs(res.volume_error) < mesh_check.VOLUME_TOLERANCE
