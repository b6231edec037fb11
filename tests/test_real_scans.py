"""The development set of real limb scans (../shared/data/scans/, see its README).

Every scan but the unitless hand model builds a splint with the default
parameters: no closed hole, each part one valid solid. The hand model is
refused under ``units=auto`` (with the size each unit would give) and builds
with ``scale_mm_per_unit=0.1``. A scan moved 1e6 mm away gives the same
lattice. Skipped when ../shared is absent; the full builds are slow (shared
with other tests through ``cached_build``).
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
             "forearm_segment_meshtbd.stl", "lowerleg_foot_kiri_2.stl", "transhumeral_positive_sts.stl",
             "transradial_stump_npulse.stl"]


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


def _check_splint(result) -> None:
    from splintcad.lattice.measure import measure

    m = measure(result.lattice)
    assert m.closed_holes == 0, m.summary()
    assert result.report["stages"]["offset"]["self_intersecting_faces"] == 0
    parts = result.splint.parts
    assert sorted(p.label for p in parts) == ["bottom", "top"]
    for part in parts:
        assert len(part.solids()) == 1 and part.is_valid, part.label


@pytest.mark.slow
@pytest.mark.parametrize("name", DEV_SCANS)
def test_dev_scan_builds_a_splint(cached_build, name):
    result = cached_build(SCANS / name)
    _check_splint(result)
    assert result.repair.units_inferred


@pytest.mark.slow
def test_handmold_builds_with_a_scale(cached_build):
    result = cached_build(_need(HANDMOLD), scale_mm_per_unit=0.1)
    _check_splint(result)
    assert result.repair.units == "scale" and result.repair.scale_to_mm == 0.1


def _lattice_of(path: Path):
    """The optimised lattice of ``path`` (stages load .. optimize), in the file's frame."""
    from splintcad.params import DesignParams
    from splintcad.pipeline import DRAFT_STAGES, BuildState, run_stages, stage_optimize

    state, _ = run_stages(BuildState(str(path), DesignParams()), DRAFT_STAGES + [("optimize", stage_optimize)],
                          progress=None)
    return state.lattice.vertices + np.asarray(state.repair.origin_mm), state.lattice.faces, state.repair


def test_a_scan_moved_far_away_gives_the_same_lattice(tmp_path):
    """1e6 mm from the origin: the stages work centred on the scan and move the lattice back."""
    path = _need(SCANS / "forearm_hand_fabcare.obj")
    mesh = trimesh.load(path, force="mesh", process=False)
    mesh.vertices = np.asarray(mesh.vertices, float) * 1000.0 + [1e6, -1e6, 1e6]  # metres -> mm, moved
    moved = tmp_path / "moved.ply"  # float64 vertices: an STL's float32 would round them to 0.06 mm
    mesh.export(moved, encoding="binary", vertex_normal=False)
    v0, f0, rep0 = _lattice_of(path)
    v1, f1, rep1 = _lattice_of(moved)
    assert rep0.units == "m" and rep1.units == "mm" and np.linalg.norm(rep1.origin_mm) > 1e6
    np.testing.assert_array_equal(f0, f1)
    size = np.ptp(v0, axis=0).max()
    assert np.abs(v1 - [1e6, -1e6, 1e6] - v0).max() < 1e-6 * size
