"""Landmarks: against the synthetic hand's ground truth, on the example forearm and the real wrist."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from splintcad.mesh.axis import limb_axis
from splintcad.mesh.landmarks import find_landmarks
from splintcad.synthetic import forearm, forearm_with_hand

TOLERANCE_MM = 5.0


@pytest.fixture(scope="module")
def hand():
    h = forearm_with_hand()
    axis = limb_axis(h.mesh)
    return h, axis, find_landmarks(h.mesh, axis)


def test_synthetic_hand_is_a_closed_skin_and_deterministic(hand):
    h, _, _ = hand
    assert h.mesh.is_watertight and h.mesh.is_winding_consistent and h.mesh.volume > 0
    again = forearm_with_hand()
    assert np.array_equal(again.mesh.vertices, h.mesh.vertices) and np.array_equal(again.mesh.faces, h.mesh.faces)
    assert h.thumb_skin.sum() > 500


@pytest.mark.parametrize("name", ["wrist", "knuckles", "thumb_base", "thumb_tip", "thumb_web"])
def test_landmark_within_5_mm_of_ground_truth(hand, name):
    h, _, lm = hand
    assert name in lm.items, lm.summary()
    assert np.linalg.norm(lm[name].position - h.truth[name]) < TOLERANCE_MM
    assert 0 < lm[name].confidence <= 1


def test_distal_end_and_directions(hand):
    h, axis, lm = hand
    # The distal end is the fingertips' level along the limb (any fingertip is it).
    t = axis.coordinates(np.stack([lm["distal_end"].position, h.truth["distal_end"]]))[:, 0]
    assert abs(t[0] - t[1]) < TOLERANCE_MM
    assert np.degrees(np.arccos(lm.thumb.direction @ h.truth["thumb_direction"])) < 10
    assert np.degrees(np.arccos(np.clip(lm.palmar @ h.truth["palmar"], -1, 1))) < 20
    # The knuckle line runs across the hand (perpendicular to the limb within 10 degrees).
    assert abs(lm["knuckles"].direction @ h.truth["limb_direction"]) < np.sin(np.radians(10))
    assert lm.limb == "upper" and lm.hand
    # Ordered distal -> proximal as on a hand: tip, knuckles, web, base, wrist.
    order = [lm[n].t_mm for n in ("thumb_tip", "knuckles", "thumb_web", "thumb_base", "wrist")]
    assert order == sorted(order)


def test_thumb_skin_found_is_the_thumb(hand):
    h, _, lm = hand
    found = np.zeros(len(h.mesh.vertices), bool)
    found[lm.thumb.skin] = True
    truth = h.thumb_skin
    assert (found & truth).sum() / truth.sum() > 0.9  # most of the thumb
    # and little else: a thin band where the thumb leaves the palm at most
    assert (found & ~truth).sum() / found.sum() < 0.15


def test_forearm_without_hand_has_no_thumb():
    mesh = forearm()
    lm = find_landmarks(mesh, limb_axis(mesh))
    assert lm.thumb is None and not lm.hand
    assert lm["distal_end"].t_mm == 0.0


def test_real_wrist_landmarks_are_sensible(wrist_scan_path, wrist_draft_path):
    from splintcad.lattice.lattice import read_lattice
    from splintcad.mesh.scan import load_scan

    scan, _ = load_scan(wrist_scan_path, "auto")
    axis = limb_axis(scan)
    lm = find_landmarks(scan, axis)
    assert lm.thumb is not None and lm.hand
    # This scan ends at the palm (fingers absent) and the thumb tip is its distal end.
    assert lm["thumb_tip"].t_mm < 5
    assert 20 < lm["thumb_web"].t_mm < 40
    assert lm["knuckles"].t_mm < lm["thumb_web"].t_mm < lm["thumb_base"].t_mm < lm["wrist"].t_mm
    assert 95 < lm["wrist"].t_mm < 125  # the narrowest stretch of the scan starts ~110 mm from its end
    # The paper's thumb hole wraps our thumb's base: its rim lies around the web-to-base segment.
    paper = read_lattice(wrist_draft_path)
    hole = paper.vertices[paper.boundary_loops[2]]
    base, web = lm.thumb.base, lm.thumb.web
    seg = web - base
    s = np.clip((hole - base) @ seg / (seg @ seg), 0, 1)
    dist = np.linalg.norm(hole - (base + s[:, None] * seg), axis=1)
    assert np.median(dist) < 25


# Lower limbs: the synthetic leg on a foot (ground truth) and the development scans.

SCANS = Path(__file__).resolve().parents[2] / "shared" / "data" / "scans"


@pytest.fixture(scope="module", params=[False, True], ids=["leg", "leg_with_knee"])
def leg(request):
    from splintcad.synthetic import lower_leg

    g = lower_leg(knee=request.param)
    return g, find_landmarks(g.mesh, limb_axis(g.mesh))


def test_synthetic_leg_landmarks_within_5_mm(leg):
    g, lm = leg
    assert lm.limb == "lower" and lm.axis is not None and not lm.hand
    # The leg's own axis, not the scan's principal one (which runs across the ankle).
    assert np.degrees(np.arccos(lm.axis.direction @ g.truth["leg_direction"])) < 3
    assert np.degrees(np.arccos(lm.axis.u @ g.truth["foot_direction"])) < 3
    for name in ("ankle", "heel", "toe_tip"):
        assert np.linalg.norm(lm[name].position - g.truth[name]) < TOLERANCE_MM, (name, lm.summary())
        assert 0.3 <= lm[name].confidence <= 0.8
    assert lm["distal_end"].t_mm == 0 and lm["heel"].t_mm < lm["ankle"].t_mm
    # Its toe balls do not branch off as digits: the foot is told by shape alone, which is worth less.
    assert any(n.startswith("no toes seen") for n in lm.notes) and lm["ankle"].confidence <= 0.5
    if "knee" in g.truth:
        assert np.linalg.norm(lm["knee"].position - g.truth["knee"]) < 2 * TOLERANCE_MM  # where two lines meet
    else:
        assert "knee" not in lm.items and any(n.startswith("no knee") for n in lm.notes)


def test_synthetic_leg_sleeve_starts_above_the_malleoli(leg):
    from splintcad.mesh.axis import profile
    from splintcad.mesh.trim import ANKLE_MARGIN_MM, plan_region
    from splintcad.params import DesignParams

    g, lm = leg
    plan = plan_region(g.mesh, lm.axis, profile(g.mesh, lm.axis), lm, DesignParams())
    assert plan.kind == "sleeve"
    assert plan.t_distal_cut - lm.axis.t_distal >= lm["ankle"].t_mm + ANKLE_MARGIN_MM - 1e-6
    if "knee" in lm.items:  # and stops short of the knee
        assert plan.t_proximal_cut - lm.axis.t_distal <= lm["knee"].t_mm - 30 + 1e-6


def _scan_region(name):
    from splintcad.params import DesignParams
    from splintcad.pipeline import (
        BuildState,
        run_stages,
        stage_axis,
        stage_load,
        stage_region,
    )

    path = SCANS / name
    if not path.is_file():
        pytest.skip(f"real scan not available ({path})")
    state = BuildState(str(path), DesignParams())
    run_stages(state, [("load", stage_load), ("axis", stage_axis)], progress=None)
    return state, lambda: run_stages(state, [("region", stage_region)], progress=None)


def test_lower_leg_scan_gets_a_sleeve_above_the_ankle():
    state, region = _scan_region("lowerleg_foot_kiri_2.stl")
    principal = state.axis
    region()
    lm = state.landmarks
    assert lm.limb == "lower" and {"ankle", "heel", "toe_tip"} <= set(lm.items) and "knee" not in lm.items
    # The region works along the leg, which the scan's principal axis (foot to knee, diagonal) is not.
    assert state.axis is lm.axis and abs(state.axis.direction @ principal.direction) < 0.97
    assert 60 < lm["ankle"].t_mm < 140 and lm["heel"].t_mm < lm["ankle"].t_mm
    assert state.region.kind == "sleeve"
    assert state.region.facts["distal_cut_mm"] >= lm["ankle"].t_mm + 20 - 1e-6
    assert state.region.facts["proximal_cut_mm"] - state.region.facts["distal_cut_mm"] > 100


def test_foot_and_ankle_scan_gets_a_sleeve_on_the_foot():
    """Too little leg above the malleoli for a sleeve there: a sleeve on the foot, along the scan's own
    axis, and the reason says why (the dev scans all build a splint)."""
    state, region = _scan_region("foot_ankle_kiri_1.stl")
    principal = state.axis
    region()
    lm = state.landmarks
    assert lm.limb == "lower" and 60 < lm["ankle"].t_mm < 110 and lm["heel"].t_mm < lm["ankle"].t_mm
    assert state.region.kind == "sleeve" and state.region.facts["on"] == "foot"
    assert state.axis is principal and lm.axis is not None
    assert "a foot with only 22 mm of leg above the malleoli" in state.region.reason, state.region.reason


def test_foot_and_ankle_scan_with_the_leg_cut_fixed_names_what_is_missing():
    """No room for a sleeve on the leg nor on the foot (the design's fractions leave 10 % of it): the
    error names the scan and says what a sleeve needs."""
    from splintcad.errors import InputError
    from splintcad.mesh.landmarks import find_landmarks
    from splintcad.mesh.trim import ShortLegError, plan_limb_region

    state, _ = _scan_region("foot_ankle_kiri_1.stl")
    lm = find_landmarks(state.scan, state.axis)
    with pytest.raises(InputError, match="a sleeve needs 40 mm") as err:
        plan_limb_region(state.scan, state.axis, state.profile, lm,
                         state.params.replace(trim_distal_fraction=0.6, trim_proximal_fraction=0.7),
                         source="foot.stl")
    assert str(err.value).startswith("foot.stl: ") and not isinstance(err.value, ShortLegError)


def test_residual_arm_is_no_foot():
    state, region = _scan_region("transradial_stump_npulse.stl")
    region()
    lm = state.landmarks
    assert lm.axis is None and lm.limb == "unknown" and set(lm.items) == {"distal_end", "joint"}
    assert state.region.kind == "sleeve"
