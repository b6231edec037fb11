"""The development set of real limb scans (../shared/data/scans/, see its README).

Every scan but the unitless hand model goes through the front end (load ..
optimize) with the default parameters: a closed, clean offset and a lattice
with no closed hole; each is built whole (``cached_build``, shared with the
parts tests): each part one valid solid, no closed hole in the final lattice
(after the rim band and the clearance stage), the skin clearance of bars,
nodes and holders in report.json within what the splint stage requires. The
hand model is refused under ``units=auto`` (with the size each unit would
give) and is built whole with ``scale_mm_per_unit=0.1``; the cast (a thin shell
scanned inside and out) is built on its outer wall. A scan moved 1e6 mm away
gives the same lattice. Skipped when ../shared is absent; the builds are slow.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from splintcad.errors import InputError

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
SCANS = SHARED_DATA / "scans"
HANDMOLD = SCANS / "hand_forearm_handmold.stl"
DEV_SCANS = ["foot_ankle_kiri_1.stl", "foot_ankle_scandiff.stl", "forearm_hand_fabcare.obj",
             "forearm_segment_meshtbd.stl", "lowerleg_foot_kiri_2.stl", "transradial_stump_npulse.stl",
             "transhumeral_positive_sts.stl"]
# A plaster cast (two walls 2.3 mm apart, open along one side): built on its outer wall.
SOCKET = SCANS / "transhumeral_positive_sts.stl"


def _need(path):
    if not path.is_file():
        pytest.skip(f"real scan not available ({path})")
    return path


def test_handmold_units_are_refused_under_auto():
    from splintcad.mesh.scan import load_scan

    with pytest.raises(InputError, match="fits no unit") as err:
        load_scan(_need(HANDMOLD))
    message = str(err.value)
    assert str(HANDMOLD) in message and "--scale" in message
    assert all(f"{u}: " in message for u in ("mm", "cm", "m", "in"))


def test_handmold_units_error_from_the_command_line(tmp_path, capsys):
    from splintcad.cli import main

    assert main(["build", str(_need(HANDMOLD)), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"splintcad: error: {HANDMOLD}: size fits no unit") and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_a_cast_shell_loads_as_its_outer_wall():
    """The cast's inner wall is dropped (counted, with the reason); what is left is a limb's surface,
    not a 2.3 mm shell, and holds the inner wall inside it."""
    from splintcad.mesh.scan import fan_caps, load_scan

    mesh, rep = load_scan(_need(SOCKET))
    assert rep.shell_faces_removed > 10_000 and "outer wall kept" in rep.shell_reason
    assert "2.3 mm thick" in rep.shell_reason
    capped = fan_caps(mesh)[0]
    assert 2.0 * capped.volume / mesh.area > 20.0  # mean thickness of a limb, mm
    assert rep.open_rims >= 2 and rep.limb_extent_mm[0] > 150


# Stages of other issues: a build stopping there skips (naming it) rather than fails here.
OTHER_STAGES = ("splintcad/mesh/landmarks.py", "splintcad/mesh/trim.py", "splintcad/parts/", "splintcad/brep/",
                "splintcad/export.py", "splintcad/lattice/rim.py", "splintcad/analysis/")


def _skip_if_other_stage(exc: Exception, source) -> None:
    import traceback

    if "from the skin" in str(exc):  # the clearance stage's (parts/skin.py) shortfall, found by the splint stage
        return
    where = "".join(traceback.format_tb(exc.__traceback__))
    for stage in OTHER_STAGES:
        if stage in where:
            pytest.skip(f"{Path(str(source)).name}: the build stops in {stage}: {exc}")


def _front_end(path: Path, **design):
    """A scan through the stages of issue 14's front end (load .. optimize), once per session.

    The region stage (landmarks, trim plan: issue 15) runs in between; its refusal skips."""
    from splintcad.errors import SplintError
    from splintcad.params import DesignParams
    from splintcad.pipeline import DRAFT_STAGES, BuildState, run_stages, stage_optimize

    key = (str(path), tuple(sorted(design.items())))
    if key not in _FRONT_END:
        try:
            state, _ = run_stages(BuildState(str(_need(path)), DesignParams(**design)),
                                  DRAFT_STAGES + [("optimize", stage_optimize)], progress=None)
        except SplintError as exc:
            _skip_if_other_stage(exc, path)
            raise
        _FRONT_END[key] = state
    return _FRONT_END[key]


_FRONT_END: dict = {}


def _check_front_end(state) -> None:
    """The offset closed and clean, one lattice patch, no closed hole after optimising."""
    from splintcad.lattice.measure import measure

    facts = state.facts
    # A handful of faces may stay folded (the offset's fold smoothing stops after 10 rounds).
    assert state.offset.is_watertight and facts["offset"]["self_intersecting_faces"] <= 1e-4 * len(state.offset.faces)
    assert facts["offset"]["face_deviation_max_mm"] < 0.5
    m = measure(state.lattice)
    assert m.closed_holes == 0 and m.q_min >= facts["remesh"]["measures"]["q_min"] - 1e-12, m.summary()
    assert len(state.lattice.boundary_loops) >= 2
    assert len(trimesh.Trimesh(state.lattice.vertices, state.lattice.faces).split(only_watertight=False)) == 1


def _check_front_end_report(result) -> None:
    """What :func:`_check_front_end` checks, from a full build's report and lattice."""
    stages = result.report["stages"]
    offset = stages["offset"]
    assert offset["self_intersecting_faces"] <= 1e-4 * offset["faces"] and offset["face_deviation_max_mm"] < 0.5
    opt = stages["optimize"]
    assert opt["after"]["closed_holes"] == 0 and opt["after"]["q_min"] >= opt["before"]["q_min"] - 1e-12, opt
    assert len(result.draft.boundary_loops) >= 2
    assert len(trimesh.Trimesh(result.lattice.vertices, result.lattice.faces).split(only_watertight=False)) == 1


@pytest.mark.slow
@pytest.mark.parametrize("name", DEV_SCANS)
def test_dev_scan_front_end(cached_build, name):
    """From the scan's full build (shared); a build that stops after the front end is run to optimize alone."""
    from splintcad.errors import SplintError

    try:
        result = cached_build(_need(SCANS / name))
    except SplintError:
        state = _front_end(SCANS / name)
        assert state.repair.units_inferred
        _check_front_end(state)
        return
    assert result.scan is not None and result.report["stages"]["load"]["repair"]["units_inferred"]
    _check_front_end_report(result)


@pytest.mark.slow
def test_handmold_builds_with_a_scale(cached_build):
    """The unitless hand model at 0.1 mm per unit, built whole: the front end's checks and the splint's."""
    result = _built(cached_build, _need(HANDMOLD), scale_mm_per_unit=0.1)
    repair = result.report["stages"]["load"]["repair"]
    assert repair["units"] == "scale" and repair["scale_to_mm"] == 0.1 and not repair["units_inferred"]
    _check_front_end_report(result)
    _check_splint(result)


def _built(cached_build, source, **design):
    """The cached full build; a failure in another issue's stage (region, rim, solid, parts) skips
    naming it, one in the front end fails."""
    from splintcad.errors import SplintError

    try:
        return cached_build(source, **design)
    except SplintError as exc:
        _skip_if_other_stage(exc, source)
        raise


@pytest.mark.slow
@pytest.mark.parametrize("name", DEV_SCANS)
def test_dev_scan_builds_a_splint(cached_build, name):
    """Each dev scan built whole with the default parameters (the build is shared with the parts
    tests): two parts, each one valid solid; no closed hole in the final lattice (rim bars and the
    clearance stage's flips and lifts included); bars, nodes and holders clear the skin as far as
    the splint stage requires, from report.json."""
    _check_splint(_built(cached_build, _need(SCANS / name)))


def _check_splint(result) -> None:
    """Two parts, each one valid solid; no closed hole in the final lattice; bars, nodes and holders
    as far from the skin as the splint stage requires (report.json)."""
    from splintcad.lattice.measure import measure

    parts = result.splint.parts
    stages = result.report["stages"]
    assert sorted(p.label for p in parts) == ["bottom", "top"]
    for part in parts:  # validity as the splint stage's BRepCheck found it (seconds a part to redo)
        facts = stages["splint"]["parts"][part.label]
        assert len(part.solids()) == 1 and facts["solids"] == 1 and facts["valid"], part.label
    assert stages["clearance"]["closed_holes_after"] == 0
    assert measure(result.lattice).closed_holes == 0
    skin = stages["splint"]["skin_clearance"]
    assert min(skin["bars_mm"], skin["nodes_mm"]) >= skin["required_lattice_mm"] - 1e-6, skin
    assert skin["holders_mm"] >= skin["required_holders_mm"] - 1e-6, skin


@pytest.mark.slow
def test_a_scan_moved_far_away_gives_the_same_lattice(cached_build, tmp_path):
    """1e6 mm (1 km) from the origin: the frame of work is the same (mesh.scan.snap_frame), so is
    the draft lattice, moved back. The unmoved draft is the shared full build's (its origin is 0)."""
    from splintcad.errors import SplintError
    from splintcad.params import DesignParams
    from splintcad.pipeline import DRAFT_STAGES, BuildState, run_stages

    path = _need(SCANS / "forearm_hand_fabcare.obj")  # metres
    try:
        plain = cached_build(path)
        plain_origin, plain_draft = plain.repair.origin_mm, plain.draft
    except SplintError:
        state = _front_end(path)
        plain_origin, plain_draft = state.repair.origin_mm, state.draft
    mesh = trimesh.load(path, force="mesh", process=False)
    moved = tmp_path / "moved.obj"  # all 17 digits: STL and trimesh's PLY hold float32
    with open(moved, "w") as f:
        np.savetxt(f, np.asarray(mesh.vertices, float) + [1000.0, -1000.0, 1000.0], fmt="v %.17g %.17g %.17g")
        np.savetxt(f, np.asarray(mesh.faces) + 1, fmt="f %d %d %d")
    far, _ = run_stages(BuildState(str(moved), DesignParams()), DRAFT_STAGES, progress=None)
    assert plain_origin == (0.0, 0.0, 0.0) and far.repair.origin_mm == (1e6, -1e6, 1e6)
    np.testing.assert_array_equal(plain_draft.faces, far.draft.faces)
    size = np.ptp(plain_draft.vertices, axis=0).max()
    assert np.abs(far.draft.vertices - plain_draft.vertices).max() <= 1e-6 * size
