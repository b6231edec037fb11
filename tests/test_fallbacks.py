"""Every fallback of the B-rep builder, reached by forcing the ways before it to fail.

``build_solid`` tries node hubs built directly, then every hub fused, then the
bisection tree at three settings; a cluster is built from split hub faces, else
from its hubs fused, else from its primitives batched, else one at a time
(``docs/brep.md``). Each test breaks the earlier ways and checks that the next
one gives one valid solid with the volume of the mesh union.
"""

from __future__ import annotations

import numpy as np
import pytest

from splintcad.brep import hubs, solid, workers
from splintcad.brep.bars import prepare_bars
from splintcad.brep.hub_faces import NotDirect
from splintcad.brep.hub_plan import plan_cuts
from splintcad.brep.mesh_check import VOLUME_TOLERANCE
from splintcad.brep.occ import from_binary, is_valid, solids_of, volume_and_centre
from splintcad.errors import StageError
from splintcad.synthetic import cylinder_lattice


@pytest.fixture(scope="module")
def patch():
    """A small patch (one-node hubs only) and its reference solid."""
    lattice = cylinder_lattice(4, 3, 13.0, 40.0)
    return lattice, solid.build_solid(lattice, workers=1)


def _check(res, ref):
    assert res.valid and res.solids == 1 and res.part.is_valid
    assert res.volume_mm3 == pytest.approx(ref.volume_mm3, rel=VOLUME_TOLERANCE)
    assert abs(res.volume_error) < VOLUME_TOLERANCE


def test_first_way_needs_no_fallback(patch):
    _, ref = patch
    assert ref.method.startswith("node hubs (one-node hubs built directly)") and ref.attempts == ()


def test_fused_hubs_when_direct_hubs_fail(patch, monkeypatch):
    lattice, ref = patch
    real = solid.fuse_hubs

    def no_direct(bars, workers, direct=True):
        if direct:
            raise StageError("direct hubs broken for this test")
        return real(bars, workers, direct=False)

    monkeypatch.setattr(solid, "fuse_hubs", no_direct)
    res = solid.build_solid(lattice, workers=1)
    assert res.method == "node hubs sewn, workers=1"
    assert len(res.attempts) == 1 and "direct hubs broken" in res.attempts[0]
    assert res.route["direct_hubs"] == 0  # every hub fused (run_cluster)
    _check(res, ref)


@pytest.mark.parametrize("broken, expected", [
    ((8,), "bisection-tree leaf=4 workers=1"),
    ((8, 4), "bisection-tree leaf=12 workers=1 fuzzy=0.0001"),
])
def test_tree_retries(patch, monkeypatch, broken, expected):
    lattice, ref = patch
    real = solid.fuse_tree

    def tree(bars, leaf, workers, fuzzy):
        if leaf in broken:
            raise StageError(f"leaf {leaf} broken for this test")
        return real(bars, leaf, workers, fuzzy)

    monkeypatch.setattr(solid, "fuse_tree", tree)
    res = solid.build_solid(lattice, method="tree", workers=1)
    assert res.method == expected and len(res.attempts) == len(broken)
    _check(res, ref)


def test_tree_after_both_hub_ways_fail(patch, monkeypatch):
    lattice, ref = patch

    def broken(bars, workers, direct=True):
        raise StageError("hubs broken for this test")

    monkeypatch.setattr(solid, "fuse_hubs", broken)
    res = solid.build_solid(lattice, workers=1)
    assert res.method == "bisection-tree leaf=8 workers=1" and len(res.attempts) == 2
    _check(res, ref)


def test_every_way_failing_is_one_clear_error(patch, monkeypatch):
    lattice, _ = patch

    def broken(*args, **kwargs):
        raise StageError("broken for this test")

    monkeypatch.setattr(solid, "fuse_hubs", broken)
    monkeypatch.setattr(solid, "fuse_tree", broken)
    with pytest.raises(StageError, match="could not fuse the lattice into a valid solid") as err:
        solid.build_solid(lattice, workers=1)
    assert str(err.value).count("broken for this test") == 5  # all five ways were tried


# --------------------------------------------------------------------------
# one cluster's ways (run_cluster)
# --------------------------------------------------------------------------
@pytest.fixture
def tight():
    """A lattice too tight to cut into one-node hubs: one cluster of all its nodes."""
    bars = prepare_bars(cylinder_lattice(4, 3, 6.0, 20.0))
    workers.install_bars(bars)
    return bars, plan_cuts(bars), np.arange(len(bars.nodes))


def _cluster_ok(result):
    """The cluster's shape, after checking its volume against its mesh union."""
    shape = from_binary(result.brep)
    assert abs(result.volume_mm3 / result.mesh_volume_mm3 - 1) < VOLUME_TOLERANCE
    return shape


def _no_union(*args, **kwargs):
    raise NotDirect("split hub faces broken for this test")


def test_cluster_one_primitive_at_a_time(tight, monkeypatch):
    """With the batched fuse broken (as OCCT's once broke on the faithful wrist lattice), the
    primitives are fused one at a time, and the cluster still has the mesh union's volume."""
    bars, cut, nodes = tight
    real = hubs.fuse

    def pairs_only(shapes, *args, **kwargs):
        if len(shapes) > 2:
            raise StageError("batched fuse broken for this test")
        return real(shapes, *args, **kwargs)

    monkeypatch.setattr(hubs, "fuse", pairs_only)
    result = hubs.run_cluster(hubs.ClusterJob(nodes, cut, False))
    assert result.way == "one_by_one"
    shape = _cluster_ok(result)
    assert is_valid(shape) and len(solids_of(shape)) == 1
    assert volume_and_centre(shape)[0] == pytest.approx(result.volume_mm3, rel=1e-3)


def test_cluster_with_every_way_failing_names_its_nodes(tight, monkeypatch):
    bars, cut, nodes = tight

    def broken(*args, **kwargs):
        raise StageError("fuse broken for this test")

    monkeypatch.setattr(hubs, "_cluster_union", _no_union)
    monkeypatch.setattr(hubs, "fuse", broken)
    with pytest.raises(StageError, match=r"hub of nodes \[0, 1"):
        hubs.run_cluster(hubs.ClusterJob(nodes, cut, True))
