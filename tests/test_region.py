"""Splint kinds and regions: the level-set cut, the wrist splint against the paper's draft, errors."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from splintcad.cli import main
from splintcad.lattice.lattice import Lattice, read_lattice
from splintcad.params import DesignParams
from splintcad.mesh.trim import cut_by_field, thumb_field, trim

# The paper's draft lattice against ours: a sample point is covered within this distance.
COVER_TOLERANCE_MM = 3.0


def _coverage(ours: Lattice, paper: Lattice, n: int = 20000) -> tuple[float, float]:
    """(share of the paper's surface within tolerance of ours, share of ours within tolerance of the paper's)."""
    a = trimesh.Trimesh(ours.vertices, ours.faces, process=False)
    b = trimesh.Trimesh(paper.vertices, paper.faces, process=False)
    pa, _ = trimesh.sample.sample_surface(a, n, seed=1)
    pb, _ = trimesh.sample.sample_surface(b, n, seed=1)
    covered = trimesh.proximity.closest_point(a, pb)[1] <= COVER_TOLERANCE_MM
    inside = trimesh.proximity.closest_point(b, pa)[1] <= COVER_TOLERANCE_MM
    return float(covered.mean()), float(inside.mean())


def _edge_gap(lattice: Lattice, points: np.ndarray, step_mm: float = 0.5) -> np.ndarray:
    """Per edge, the smallest distance (mm) from the edge's centre line to ``points``."""
    from scipy.spatial import cKDTree

    a, b = lattice.vertices[lattice.edges[:, 0]], lattice.vertices[lattice.edges[:, 1]]
    n = int(np.ceil(np.linalg.norm(b - a, axis=1).max() / step_mm)) + 1
    s = np.linspace(0, 1, n)
    samples = a[:, None] + s[None, :, None] * (b - a)[:, None]
    d, _ = cKDTree(points).query(samples.reshape(-1, 3))
    return d.reshape(len(a), n).min(axis=1)


def test_cut_by_field_follows_the_zero_set():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    # A plane field cuts exactly like trimesh's plane slice.
    kept_v, kept_f = cut_by_field(v, f, v[:, 2] - 5.0)
    ours = trimesh.Trimesh(kept_v, kept_f, process=False)
    ref = trimesh.intersections.slice_mesh_plane(sphere, [0, 0, 1], [0, 0, 5.0])
    assert abs(ours.area - ref.area) < 1e-6 * ref.area
    assert ours.is_winding_consistent and len(Lattice(kept_v, kept_f).boundary_loops) == 1
    # A curved field (outside a ball about a surface point): one smooth rim on its zero set.
    centre = np.array([0.0, 0.0, 30.0])
    field = np.linalg.norm(v - centre, axis=1) - 12.0
    kept_v, kept_f = cut_by_field(v, f, field)
    lat = Lattice(kept_v, kept_f)
    (rim,) = lat.boundary_loops
    assert np.abs(np.linalg.norm(kept_v[rim] - centre, axis=1) - 12.0).max() < 0.2
    assert np.linalg.norm(kept_v - centre, axis=1).min() >= 12.0 - 0.2  # cut points: linear interpolation


def test_bad_region_parameters_fail_before_any_heavy_stage(wrist_scan_path, tmp_path, capsys, monkeypatch):
    import splintcad.pipeline as pipeline

    def no_offset(*args, **kwargs):
        raise AssertionError("the offset ran before the region was checked")

    monkeypatch.setattr(pipeline, "offset_surface", no_offset)
    out = tmp_path / "out"
    cases = [
        (["--trim-proximal", "400"], "beyond the scan"),
        (["--thumb-clearance", "-1"], "thumb_clearance_mm = -1 is out of range"),
    ]
    for extra, message in cases:
        assert main(["build", str(wrist_scan_path), "-o", str(out), *extra]) == 2
        err = capsys.readouterr().err
        assert err.startswith("splintcad: error:") and message in err and "Traceback" not in err
    config = tmp_path / "far.toml"
    config.write_text("[design]\ndistal_offset_mm = 150.0\n")
    assert main(["build", str(wrist_scan_path), "-o", str(out), "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert str(wrist_scan_path) in err and "proximal of the wrist" in err
    assert not out.exists()


def test_wrist_kind_on_a_forearm_without_hand_names_what_is_missing(tmp_path, capsys, monkeypatch):
    import splintcad.pipeline as pipeline

    monkeypatch.setattr(pipeline, "offset_surface", lambda *a, **k: (_ for _ in ()).throw(AssertionError))
    assert main(["build", "--example", "-o", str(tmp_path / "out"), "--kind", "wrist"]) == 2
    err = capsys.readouterr().err
    assert "needs a hand with a thumb" in err and "no thumb" in err and "kind = sleeve" in err


def test_example_auto_is_a_sleeve(example_draft_state):
    state, report = example_draft_state
    assert state.region.kind == "sleeve" and "no thumb" in state.region.reason
    assert report["stages"]["trim"]["kind"] == "sleeve"


def test_forced_sleeve_is_todays_patch(wrist_sleeve_state):
    """kind = sleeve cuts where the forearm band always did (90 and 190.5 mm from the wrist scan's end)."""
    state, report = wrist_sleeve_state
    assert state.region.kind == "sleeve"
    assert abs(report.distal_cut_mm - 90.0) < 0.5 and abs(report.proximal_cut_mm - 190.47) < 0.5
    # The sleeve path is the plane cut of old, unchanged: the same patch as trimming without a plan.
    old, _ = trim(state.offset, state.axis, state.profile, DesignParams())
    assert np.array_equal(old.vertices, state.patch.vertices) and np.array_equal(old.faces, state.patch.faces)


def test_wrist_default_covers_the_papers_draft_and_frees_the_thumb(wrist_draft_state, wrist_draft_path):
    state, report = wrist_draft_state
    assert state.region.kind == "wrist" and report["stages"]["trim"]["kind"] == "wrist"
    paper = read_lattice(wrist_draft_path)
    covered, inside = _coverage(state.draft, paper)
    assert covered >= 0.90 and inside >= 0.90, (covered, inside)
    # Proximal, distal and thumb rims (two if the thumb opening joins the distal rim).
    assert len(state.draft.boundary_loops) in (2, 3)
    assert len(state.patch.split(only_watertight=False)) == 1
    # Thumb free: every bar's surface keeps the clearance from the thumb's skin.
    p = state.params
    gap = _edge_gap(state.draft, state.region.thumb_skin) - p.rim_bar_radius
    assert gap.min() >= p.thumb_clearance_mm - 0.5, gap.min()
    # Nothing of the patch lies inside the opening.
    assert thumb_field(np.asarray(state.patch.vertices), state.region).min() > -0.25  # cut points interpolate
