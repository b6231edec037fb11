"""Stage 3: trim the offset surface to the splint region.

The region depends on the splint kind (``DesignParams.kind``), chosen before
any heavy stage by :func:`plan_region` from the scan's landmarks
(:mod:`splintcad.landmarks`):

- ``sleeve``: two planes perpendicular to the limb axis bound the splint. Their
  positions come from the design (mm from the distal end, or fractions of the
  scan's length); the distal one is moved proximally, if needed, to stop short
  of the hand: where the cross-section, walking distally from the wrist (the
  narrowest section), splits into several curves (digits) or grows wider than
  ``HAND_WIDTH_RATIO`` times the wrist. So a sleeve never covers fingers or the
  thumb.
- ``wrist`` (wrist immobilisation): a proximal rim ``wrist_proximal_fraction``
  of the forearm's length proximal of the wrist (kept ``proximal_margin_mm``
  short of the scan's end), a distal rim across the palm ``distal_offset_mm``
  proximal of the distal palmar crease and the knuckles (a plane along the
  knuckle line), and a thumb opening: everything within the thumb's tube (base
  to tip) widened by the clearance, and within ``thumb_clearance_mm`` plus the
  rim bar radius of the thumb's skin, is cut away. The rims follow the zero
  set of one smooth field (:func:`cut_by_field`), not the triangle edges.
- ``auto``: ``wrist`` when the scan shows a hand with a thumb, else ``sleeve``.

User planes cut too; the splint keeps the side each normal points to. Of what
remains, the one connected piece that wraps around the axis is the patch.

Open rims. Where the scan is open (its cuts), the offset surface wraps a cap
that is no skin, so the splint region must stay clear of every rim of the skin
(:func:`splintcad.mesh.offset.skin_rims`): default cuts (not given in mm) are moved
towards the middle (sleeve: both cuts; wrist: the proximal rim)
until each rim in the distal or proximal half lies at least
``offset + RIM_CLEARANCE_MM`` beyond them along the axis, and
:func:`check_rims` refuses a patch that still comes closer, naming the rim.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..errors import InputError, StageError
from ..lattice.lattice import Lattice, unique_edges
from ..params import DesignParams, Plane
from ..threads import threads
from .axis import LimbAxis, Profile
from .axis import profile as section_profile
from .landmarks import Landmarks
from .offset import skin_rims

HAND_WIDTH_RATIO = 1.25  # the thenar web starts where the section is 25 % wider than the wrist
HAND_MARGIN_MM = 3.0  # keep this far proximal of where the hand starts
WRAP_BINS = 36  # a piece "wraps the axis" when its faces fill these angular bins
WRAP_MIN_FILLED = 33
FOREARM_PER_WRIST_PERIMETER = 1.6  # forearm length (wrist to elbow) ~ 1.6 x wrist circumference, adults
MIN_STRETCH_MM = 40.0  # a splint shorter than this along the limb holds nothing
JOINTS = ("elbow", "knee", "ankle", "joint")  # landmarks a sleeve keeps clear of
JOINT_MARGIN_MM = 30.0  # a sleeve's rims stay this far from a joint's bend
ANKLE_MARGIN_MM = 20.0  # a sleeve on a leg starts this far above the malleoli (clear of them and the foot)
THUMB_SKIN_SAMPLE_MM2 = 0.25  # one thumb-skin sample per this area for the clearance distances
CORNER_FRACTION = 1.0  # the thumb opening meets the distal rim in a round of this x the strut spacing
CHORD_MARGIN_MM = 1.5  # rim bars are chords of the cut curve: a 13 mm chord of a 15-20 mm radius sags this much
RIM_CLEARANCE_MM = 5.0  # skin kept between a bar centreline's foot and an open rim of the scan


@dataclass(frozen=True)
class TrimReport:
    """Where the patch was cut. Axial positions ``t`` in mm along the limb axis."""

    t_distal_cut: float
    t_proximal_cut: float
    distal_cut_mm: float  # from the distal end of the scan
    proximal_cut_mm: float
    hand_start_t: float | None  # where the hand was detected, if it was
    wrist_t: float
    planes: tuple[Plane, ...]
    dropped_pieces: int
    dropped_area_mm2: float
    boundary_loops: int
    area_mm2: float
    kind: str = "sleeve"
    reason: str = ""
    region: dict = field(default_factory=dict)  # the kind's own facts (landmark-relative positions)

    def as_dict(self) -> dict:
        d = self.__dict__.copy()
        d["planes"] = [{"point": list(p.point), "normal": list(p.normal)} for p in self.planes]
        return d


@dataclass(frozen=True, eq=False)
class RegionPlan:
    """Where the splint goes, decided from the landmarks before the offset is built.

    ``sleeve``: cuts at ``t_distal_cut`` and ``t_proximal_cut`` (mm along the
    axis). ``wrist``: ``distal_plane`` and ``proximal_plane`` (the side each
    normal points to is kept) and a thumb opening: the tube of radius
    ``thumb_tube_mm`` about ``thumb_segment`` and everything within
    ``thumb_skin_mm`` of ``thumb_skin`` (points on the thumb's skin) is cut away.
    """

    kind: str
    reason: str
    t_distal_cut: float
    t_proximal_cut: float
    wrist_t: float
    hand_t: float | None
    distal_plane: Plane | None = None
    proximal_plane: Plane | None = None
    thumb_segment: tuple[np.ndarray, np.ndarray] | None = None
    thumb_tube_mm: float = 0.0
    thumb_skin: np.ndarray | None = None
    thumb_skin_mm: float = 0.0
    corner_mm: float = 0.0
    facts: dict = field(default_factory=dict)


class ShortLegError(InputError):
    """A leg on a foot with too little leg above the malleoli for a sleeve there (``leg_mm`` of it)."""

    def __init__(self, path: str | os.PathLike, problem: str, leg_mm: float):
        super().__init__(path, problem)
        self.leg_mm = leg_mm


def plan_limb_region(scan: trimesh.Trimesh, axis: LimbAxis, limb_profile: Profile, landmarks: Landmarks,
                     params: DesignParams, source: str | os.PathLike = "scan"
                     ) -> tuple[RegionPlan, LimbAxis, Profile]:
    """(the region, the axis and profile it is cut square to) for a scan with these landmarks.

    A leg on a foot is cut square to the leg's own axis (``landmarks.axis``).
    A foot scan with too little leg above the malleoli for a sleeve there (a
    foot-and-ankle scan) gets a sleeve on the foot along the scan's own axis
    instead, its reason saying so, unless the design fixes the kind's cuts.
    """
    leg = landmarks.axis
    if leg is None:
        return plan_region(scan, axis, limb_profile, landmarks, params, source), axis, limb_profile
    leg_profile = section_profile(scan, leg)
    try:
        return plan_region(scan, leg, leg_profile, landmarks, params, source), leg, leg_profile
    except ShortLegError as short:
        foot = Landmarks("lower", {}, notes=landmarks.notes)  # no joints along the foot's own axis
        plan = plan_region(scan, axis, limb_profile, foot, params, source)
        reason = (f"{'auto' if params.kind == 'auto' else 'kind = sleeve'}: a foot with only "
                  f"{short.leg_mm:.0f} mm of leg above the malleoli (a sleeve there needs {MIN_STRETCH_MM:g} mm), "
                  f"so a sleeve on the foot, along the scan's own axis")
        return dataclasses.replace(plan, reason=reason, facts={**plan.facts, "on": "foot"}), axis, limb_profile


def plan_region(scan: trimesh.Trimesh, axis: LimbAxis, profile: Profile, landmarks: Landmarks,
                params: DesignParams, source: str | os.PathLike = "scan") -> RegionPlan:
    """The splint kind and its cut positions, checked against the scan (cheap: no offset needed).

    Raises :class:`InputError` naming ``source`` when a region parameter puts a
    rim beyond the scan or leaves too short a splint.
    """
    try:
        kind, reason = choose_kind(landmarks, params)
    except ValueError as exc:
        raise InputError(source, str(exc)) from None
    length = axis.length_mm
    for name in ("trim_distal_mm", "trim_proximal_mm"):
        value = getattr(params, name)
        if value is not None and not 0 <= value <= length:
            raise InputError(source, f"{name} = {value:g} mm lies beyond the scan, whose axis runs "
                                     f"0-{length:.0f} mm from the distal end")
    if kind == "sleeve":
        try:
            t_distal, t_proximal, wrist_t, hand_t = default_cuts(axis, profile, params, skin_rims(scan))
        except StageError as exc:
            raise InputError(source, str(exc)) from None
        facts: dict = {}
        joints = [lm for name, lm in landmarks.items.items() if name in JOINTS]
        if joints and params.trim_distal_mm is None and params.trim_proximal_mm is None:
            # The longest clear stretch: a sleeve does not cross a joint; on a leg it stays above the
            # malleoli (the foot below the ankle is no place for a sleeve).
            ankle = landmarks.get("ankle")
            floor = axis.t_distal if ankle is None else axis.t_distal + ankle.t_mm + ANKLE_MARGIN_MM
            cuts = sorted(axis.t_distal + j.t_mm for j in joints if j.name != "ankle")
            cuts = [c for c in cuts if c > floor]
            edges = [floor, *cuts, axis.t_proximal]
            stretches = [(a + (JOINT_MARGIN_MM if i > 0 else 0.0), b - (JOINT_MARGIN_MM if i < len(cuts) else 0.0))
                         for i, (a, b) in enumerate(itertools.pairwise(edges))]
            # Longest once the cuts that keep clear of the scan's open rims are applied too.
            a, b = max(stretches, key=lambda s: min(s[1], t_proximal) - max(s[0], t_distal))
            names = ", ".join(f"{j.name} at {j.t_mm:.0f} mm" for j in joints)
            t_distal, t_proximal = max(t_distal, a), min(t_proximal, b)
            if t_proximal - t_distal < MIN_STRETCH_MM:
                left = max(t_proximal - t_distal, 0)
                if ankle is not None and not cuts:
                    raise ShortLegError(source, f"a foot and only {left:.0f} mm of leg between {ANKLE_MARGIN_MM:g} mm "
                                             f"above the malleoli (ankle {ankle.t_mm:.0f} mm above the sole) and "
                                             f"the scan's proximal cut; a sleeve needs {MIN_STRETCH_MM:g} mm: scan "
                                             f"more of the leg", left)
                raise InputError(source, f"no hand and only {left:.0f} mm of limb between "
                                         f"the cut and the joint ({names}); a sleeve needs {MIN_STRETCH_MM:g} mm")
            facts["clear_stretch_mm"] = [round(a - axis.t_distal, 1), round(b - axis.t_distal, 1)]
            facts["joints"] = names
            if ankle is not None and t_distal == a:
                facts["distal_rim_from"] = f"{ANKLE_MARGIN_MM:g} mm above the ankle (malleoli level)"
        if t_proximal - t_distal < MIN_STRETCH_MM:
            raise InputError(source, f"a sleeve needs {MIN_STRETCH_MM:g} mm of limb; the cuts leave only "
                                     f"{t_proximal - t_distal:.0f} mm ({t_distal - axis.t_distal:.0f}-"
                                     f"{t_proximal - axis.t_distal:.0f} mm from the distal end)")
        return RegionPlan("sleeve", reason, t_distal, t_proximal, wrist_t, hand_t,
                          facts={"distal_cut_mm": t_distal - axis.t_distal,
                                 "proximal_cut_mm": t_proximal - axis.t_distal, **facts})
    return _plan_wrist(scan, axis, profile, landmarks, params, reason, source)


def choose_kind(landmarks: Landmarks, params: DesignParams) -> tuple[str, str]:
    """(kind, why) for ``params.kind`` on a scan with these landmarks.

    Raises ``ValueError`` naming what is missing when ``kind = wrist`` finds no hand.
    """
    has_hand = landmarks.thumb is not None and landmarks.get("wrist") is not None and landmarks.hand
    if params.kind == "sleeve":
        return "sleeve", "kind = sleeve in the design"
    if params.kind == "wrist":
        if not has_hand:
            missing = "thumb" if landmarks.thumb is None else "wrist and knuckles"
            raise ValueError(f"kind = wrist needs a hand with a thumb, but no {missing} was found on the scan "
                             f"(landmarks: {landmarks.summary()}); use kind = sleeve")
        return "wrist", "kind = wrist in the design"
    if params.trim_distal_mm is not None:
        return "sleeve", "auto: the design fixes the distal cut (trim_distal_mm), so a sleeve"
    if has_hand:
        th = landmarks["thumb_web"]
        return "wrist", (f"auto: a hand with a thumb (web {th.t_mm:.0f} mm from the distal end, confidence "
                         f"{th.confidence:.1f}) and a wrist {landmarks['wrist'].t_mm:.0f} mm from it, so a "
                         f"wrist splint")
    if landmarks.limb == "lower" and landmarks.get("ankle") is not None:
        return "sleeve", (f"auto: a leg on a foot (ankle {landmarks['ankle'].t_mm:.0f} mm above the sole), so a "
                          f"sleeve on the leg above the malleoli")
    why = "no thumb was found" if landmarks.thumb is None else "no wrist was found proximal of the thumb"
    return "sleeve", f"auto: {why}, so a sleeve on the longest clear stretch of the limb"


def _plan_wrist(scan, axis, profile, lm: Landmarks, params, reason, source) -> RegionPlan:
    t0 = axis.t_distal
    wrist = lm["wrist"]
    wrist_t = t0 + wrist.t_mm
    elbow = lm.get("elbow")
    if elbow is not None and elbow.t_mm > wrist.t_mm:
        forearm_mm = elbow.t_mm - wrist.t_mm
        forearm_how = "wrist to elbow"
    else:
        perimeter = float(np.interp(wrist_t, profile.t, profile.perimeter_mm))
        forearm_mm = FOREARM_PER_WRIST_PERIMETER * perimeter
        forearm_how = f"estimated as {FOREARM_PER_WRIST_PERIMETER:g} x the wrist's perimeter ({perimeter:.0f} mm)"
    end_limit = min(axis.t_proximal - params.proximal_margin_mm, rim_limits(skin_rims(scan), axis, params)[1])
    if params.trim_proximal_mm is not None:
        t_prox = t0 + params.trim_proximal_mm
        prox_how = "trim_proximal_mm"
    else:
        t_prox = wrist_t + params.wrist_proximal_fraction * forearm_mm
        prox_how = f"{params.wrist_proximal_fraction:.2f} of the forearm length proximal of the wrist"
        if t_prox > end_limit:
            t_prox = end_limit
            prox_how = (f"{params.proximal_margin_mm:g} mm short of the scan's proximal end (the forearm "
                        f"fraction would reach past it)")
    if t_prox - wrist_t < MIN_STRETCH_MM:
        raise InputError(source, f"the proximal rim ({t_prox - t0:.0f} mm from the distal end) leaves only "
                                 f"{t_prox - wrist_t:.0f} mm of forearm proximal of the wrist "
                                 f"({wrist.t_mm:.0f} mm); a wrist splint needs {MIN_STRETCH_MM:g} mm")
    # Distal rim: a plane along the knuckle line, distal_offset_mm proximal of crease and knuckles.
    knuckles = lm["knuckles"]
    k_dir = knuckles.direction
    normal = axis.direction - (axis.direction @ k_dir) * k_dir
    normal /= np.linalg.norm(normal)
    distal_point = knuckles.position + params.distal_offset_mm * normal
    distal_plane = Plane(tuple(distal_point), tuple(normal))
    if (distal_point - axis.origin) @ axis.direction >= t_prox:
        raise InputError(source, "the distal rim lies proximal of the proximal rim; lower distal_offset_mm")
    if (distal_point - axis.origin) @ axis.direction >= wrist_t:
        raise InputError(source, f"distal_offset_mm = {params.distal_offset_mm:g} puts the distal rim proximal "
                                 f"of the wrist ({wrist.t_mm - knuckles.t_mm:.0f} mm from the knuckles), so the "
                                 f"splint would not cross the wrist")
    proximal_plane = Plane(tuple(axis.point(t_prox)), tuple(-axis.direction))
    # Thumb opening.
    thumb = lm.thumb
    rim_r = params.rim_bar_radius
    skin_mm = params.thumb_clearance_mm + rim_r + CHORD_MARGIN_MM
    tube_mm = thumb.radius_mm + params.offset_mm + skin_mm
    skin_pts = _thumb_skin_points(scan, thumb.skin)
    facts = {
        "wrist_mm": wrist.t_mm, "knuckles_mm": knuckles.t_mm,
        "forearm_length_mm": round(forearm_mm, 1), "forearm_length_from": forearm_how,
        "proximal_rim_mm": t_prox - t0, "proximal_rim_from": prox_how,
        "distal_rim_mm_at_knuckle_centre": float((distal_point - axis.origin) @ axis.direction - t0),
        "distal_rim_from": f"{params.distal_offset_mm:g} mm proximal of the knuckles and the distal palmar crease",
        "thumb_opening": {"tube_radius_mm": round(tube_mm, 2), "skin_clearance_mm": round(skin_mm, 2),
                          "from": "the thumb's tube (CMC to tip) widened by offset, clearance and rim bar; "
                                  "and every point within clearance + rim bar radius + chord sag of its skin"},
    }
    d_cut = (distal_point - axis.origin) @ axis.direction
    return RegionPlan("wrist", reason, float(d_cut), float(t_prox), wrist_t, None, distal_plane, proximal_plane,
                      (thumb.base, thumb.tip), tube_mm, skin_pts, skin_mm, CORNER_FRACTION * params.spacing_mm,
                      facts)


def _thumb_skin_points(scan: trimesh.Trimesh, skin_vertices: np.ndarray) -> np.ndarray:
    """Dense points on the scan's faces whose vertices are all thumb skin (deterministic)."""
    on = np.zeros(len(scan.vertices), bool)
    on[skin_vertices] = True
    faces = np.flatnonzero(on[scan.faces].all(axis=1))
    if len(faces) == 0:
        return np.asarray(scan.vertices)[skin_vertices]
    sub = scan.submesh([faces], append=True)
    n = int(np.clip(sub.area / THUMB_SKIN_SAMPLE_MM2, 100, 200_000))
    pts, _ = trimesh.sample.sample_surface(sub, n, seed=0)
    return np.vstack([pts, sub.vertices])


def hand_start(profile: Profile) -> tuple[float, float | None]:
    """(wrist t, t where the hand starts or None) from the cross-section profile, mm."""
    width = profile.width_mm
    body = width >= 0.6 * np.median(width[width > 0])  # exclude the thin end caps
    idx = np.flatnonzero(body)
    distal_half = idx[profile.t[idx] <= np.median(profile.t[idx])]
    # The wrist: the narrowest single-curve section of the distal half (where the
    # section splits into palm and thumb, the palm alone can be narrower).
    single = distal_half[profile.loops[distal_half] == 1]
    wrist = single[np.argmin(width[single])] if len(single) else distal_half[np.argmin(width[distal_half])]
    # Walk distally from the wrist (t decreasing) to the first hand-like section.
    distal = np.arange(wrist, -1, -1)
    handlike = (profile.loops[distal] > 1) | (width[distal] > HAND_WIDTH_RATIO * width[wrist])
    handlike &= body[distal] | (profile.loops[distal] > 1)
    if not handlike.any():
        return float(profile.t[wrist]), None
    return float(profile.t[wrist]), float(profile.t[distal[np.argmax(handlike)]])


def rim_ranges(rims: tuple[np.ndarray, ...], axis: LimbAxis) -> list[tuple[float, float]]:
    """Axial extent (t min, t max), mm, of each open rim (``(n, 2, 3)`` segments)."""
    out = []
    for rim in rims:
        t = axis.coordinates(rim.reshape(-1, 3))[:, 0]
        out.append((float(t.min()), float(t.max())))
    return out


def rim_limits(rims: tuple[np.ndarray, ...], axis: LimbAxis, params: DesignParams) -> tuple[float, float]:
    """(lowest distal cut t, highest proximal cut t), mm, that keep clear of the open ``rims``:
    the ends of the longest stretch of the axis that no rim's axial extent, grown by ``offset +
    RIM_CLEARANCE_MM``, reaches into (a scan cut at both ends: the stretch between its cuts; a
    cast with a window along its side: the clear part beside the window). Unlimited (-inf,
    inf) at an end of the scan with no rim there."""
    margin = params.offset_mm + RIM_CLEARANCE_MM
    blocked = sorted((lo - margin, hi + margin) for lo, hi in rim_ranges(rims, axis))
    if not blocked:
        return -np.inf, np.inf
    free, start = [], -np.inf
    for lo, hi in blocked:
        if lo > start:
            free.append((start, lo))
        start = max(start, hi)
    free.append((start, np.inf))
    clip = lambda t: min(max(t, axis.t_distal), axis.t_proximal)  # noqa: E731
    return max(free, key=lambda ab: (clip(ab[1]) - clip(ab[0]), -ab[0]))


#: A sleeve's distal cut is where the limb's section is at least this many strut spacings across its
#: narrow side: a lattice wraps nothing thinner (a foot's toes) without its bars cutting through it.
MIN_SECTION_SPACINGS = 2.0


def thick_from(axis: LimbAxis, profile: Profile, params: DesignParams) -> float:
    """The first t (mm) from the distal end where the section's narrow side (its width, mm) reaches
    ``MIN_SECTION_SPACINGS`` x ``spacing_mm``; the distal end when none does."""
    t = np.asarray(profile.t, float)
    narrow = np.minimum(np.asarray(profile.width_mm, float), np.asarray(profile.depth_mm, float))
    ok = np.flatnonzero(narrow >= MIN_SECTION_SPACINGS * params.spacing_mm)
    return float(t[ok[0]]) if len(ok) else float(axis.t_distal)


def default_cuts(axis: LimbAxis, profile: Profile, params: DesignParams,
                 rims: tuple[np.ndarray, ...] = ()) -> tuple[float, float, float, float | None]:
    """(t of distal cut, t of proximal cut, wrist t, hand-start t) for a design, mm.

    Cuts not given in mm stay ``offset + RIM_CLEARANCE_MM`` short of the open
    ``rims`` that lie in the distal or the proximal half of the axis.
    """
    length = axis.length_mm
    distal = params.trim_distal_mm if params.trim_distal_mm is not None else params.trim_distal_fraction * length
    proximal = (params.trim_proximal_mm if params.trim_proximal_mm is not None
                else params.trim_proximal_fraction * length)
    t_distal, t_proximal = axis.t_distal + distal, axis.t_distal + proximal
    wrist_t, hand_t = hand_start(profile)
    if hand_t is not None and params.trim_distal_mm is None:
        t_distal = max(t_distal, hand_t + HAND_MARGIN_MM)
    low, high = rim_limits(rims, axis, params)
    if params.trim_distal_mm is None:
        t_distal = max(t_distal, low, thick_from(axis, profile, params))
    if params.trim_proximal_mm is None:
        t_proximal = min(t_proximal, high)
    if not t_distal < t_proximal:
        raise StageError(f"trim planes leave nothing: distal cut at {t_distal - axis.t_distal:.1f} mm, "
                         f"proximal cut at {t_proximal - axis.t_distal:.1f} mm from the distal end")
    return t_distal, t_proximal, wrist_t, hand_t


def region_planes(plan: RegionPlan, axis: LimbAxis) -> tuple[Plane, Plane]:
    """The two planes that bound ``plan``'s region (normals to the kept side): everything the trim
    keeps lies between them, so the offset needs the skin near them only."""
    if plan.kind == "sleeve":
        return (Plane(tuple(axis.point(plan.t_distal_cut)), tuple(axis.direction)),
                Plane(tuple(axis.point(plan.t_proximal_cut)), tuple(-np.asarray(axis.direction))))
    return plan.distal_plane, plan.proximal_plane


def trim(surface: trimesh.Trimesh, axis: LimbAxis, profile: Profile,
         params: DesignParams, plan: RegionPlan | None = None,
         rims: tuple[np.ndarray, ...] = ()) -> tuple[trimesh.Trimesh, TrimReport]:
    """The open patch of ``surface`` the splint covers, and where it was cut.

    ``plan`` comes from :func:`plan_region`; without one the patch is a sleeve.
    ``rims``: the scan's open rims (:func:`splintcad.mesh.offset.skin_rims`); a
    patch that comes near one is refused (:func:`check_rims`).
    """
    if plan is None or plan.kind == "sleeve":
        if plan is None:
            t_distal, t_proximal, wrist_t, hand_t = default_cuts(axis, profile, params)
        else:
            t_distal, t_proximal, wrist_t, hand_t = plan.t_distal_cut, plan.t_proximal_cut, plan.wrist_t, plan.hand_t
        planes = (Plane(tuple(axis.point(t_distal)), tuple(axis.direction)),
                  Plane(tuple(axis.point(t_proximal)), tuple(-axis.direction))) + params.planes
        patch = surface
        region: dict = {}
    else:
        t_distal, t_proximal, wrist_t, hand_t = plan.t_distal_cut, plan.t_proximal_cut, plan.wrist_t, None
        patch, region = wrist_patch(surface, plan)
        planes = (plan.distal_plane, plan.proximal_plane) + params.planes
        planes_to_cut = params.planes
    for plane in (planes if plan is None or plan.kind == "sleeve" else planes_to_cut):
        patch = trimesh.intersections.slice_mesh_plane(
            patch, plane_normal=np.asarray(plane.normal, float), plane_origin=np.asarray(plane.point, float),
            cap=False)
        if patch is None or len(patch.faces) == 0:
            raise StageError(f"nothing of the surface is left after cutting with plane {plane}")
    # slice_mesh_plane adds cut vertices per face; merge them or the rim falls apart.
    patch.merge_vertices()
    pieces = _pieces(patch)
    wrapping = [p for p in pieces if _wraps_axis(p, axis)]
    if not wrapping:
        raise StageError(f"no piece of the trimmed surface wraps around the limb axis "
                         f"({len(pieces)} pieces remain); check the trim planes")
    if len(wrapping) > 1:
        raise StageError(f"the trim planes leave {len(wrapping)} disjoint patches around the limb axis; "
                         f"a splint is one patch: move or remove a plane")
    kept = wrapping[0]
    kept.remove_unreferenced_vertices()
    dropped = [p for p in pieces if p is not kept]
    loops = _count_boundary_loops(kept)
    check_rims(kept, rims, axis, params.offset_mm + RIM_CLEARANCE_MM)
    return kept, TrimReport(
        t_distal_cut=t_distal, t_proximal_cut=t_proximal,
        distal_cut_mm=t_distal - axis.t_distal, proximal_cut_mm=t_proximal - axis.t_distal,
        hand_start_t=hand_t, wrist_t=wrist_t, planes=planes,
        dropped_pieces=len(dropped), dropped_area_mm2=float(sum(p.area for p in dropped)),
        boundary_loops=loops, area_mm2=float(kept.area),
        kind="sleeve" if plan is None else plan.kind, reason="" if plan is None else plan.reason,
        region={**({} if plan is None else plan.facts), **region})


def wrist_patch(surface: trimesh.Trimesh, plan: RegionPlan) -> tuple[trimesh.Trimesh, dict]:
    """``surface`` cut to a wrist splint: between the two rims, without the thumb opening.

    One cut along the zero set of a smooth minimum of three signed fields (mm,
    positive = kept): the two rim planes and the thumb opening. The smooth
    minimum (blend width ``plan.corner_mm``) rounds the corner where the thumb
    opening meets the distal rim, which would otherwise leave a sliver of
    lattice (a closed hole) in its wedge.
    """
    v = np.asarray(surface.vertices)
    distal, proximal = ((v - np.asarray(p.point)) @ np.asarray(p.normal)
                        for p in (plan.distal_plane, plan.proximal_plane))
    thumb = thumb_field(v, plan)
    f = np.minimum(smooth_min(distal, thumb, plan.corner_mm), proximal)
    vertices, faces = cut_by_field(v, np.asarray(surface.faces), f)
    patch = trimesh.Trimesh(vertices, faces, process=False)
    return patch, {}


#: Thumb skin searched for by :func:`thumb_gap_mm` within this distance of the bars first (mm).
THUMB_GAP_REACH_MM = 40.0


def thumb_gap_mm(lattice: Lattice, bar_radii: np.ndarray, plan: RegionPlan, step_mm: float = 0.5) -> float:
    """Smallest gap (mm) between any bar's surface (radius per ``lattice.edges``) and the thumb's skin."""
    a, b = lattice.vertices[lattice.edges[:, 0]], lattice.vertices[lattice.edges[:, 1]]
    n = int(np.ceil(np.linalg.norm(b - a, axis=1).max() / step_mm)) + 1
    s = np.linspace(0.0, 1.0, n)
    samples = (a[:, None] + s[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
    tree = cKDTree(plan.thumb_skin)
    radii = np.broadcast_to(np.asarray(bar_radii, float), (len(a),))
    # Samples beyond THUMB_GAP_REACH_MM are left out (a far query is the costly one) when the
    # nearest gap is surely among the others; the same gap either way.
    d, _ = tree.query(samples, distance_upper_bound=THUMB_GAP_REACH_MM, workers=threads())
    gap = float((d.reshape(len(a), n).min(axis=1) - radii).min())
    if not gap <= THUMB_GAP_REACH_MM - float(radii.max(initial=0.0)):
        d, _ = tree.query(samples, workers=threads())
        gap = float((d.reshape(len(a), n).min(axis=1) - radii).min())
    return gap


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum of two fields: ``min(a, b)`` where they differ by ``k`` or more, below it
    (by at most ``k / 4``) where they are close, so the zero set has no corner."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def thumb_field(points: np.ndarray, plan: RegionPlan) -> np.ndarray:
    """Signed distance (mm) outside the thumb opening: negative inside it."""
    base, tip = plan.thumb_segment
    axis_v = tip - base
    s = np.clip((points - base) @ axis_v / (axis_v @ axis_v), 0.0, 1.0)
    tube = np.linalg.norm(points - (base + s[:, None] * axis_v), axis=1) - plan.thumb_tube_mm
    f = tube.copy()
    near = tube < plan.thumb_skin_mm + 20.0  # only these can be within reach of the thumb's skin
    if near.any():
        # Skin farther than thumb_skin_mm + the largest tube value cannot lower f: not searched for.
        reach = max(float(tube[near].max()) + plan.thumb_skin_mm + 1.0, 0.0)
        d, _ = cKDTree(plan.thumb_skin).query(points[near], distance_upper_bound=reach, workers=threads())
        f[near] = np.minimum(tube[near], d - plan.thumb_skin_mm)
    return f


def cut_by_field(vertices: np.ndarray, faces: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The part of a triangle mesh where the per-vertex field ``f`` >= 0, cut along ``f = 0``.

    Crossing edges get one new vertex each (linear interpolation of ``f``), shared
    by both faces of the edge, so the cut is a connected polyline that follows
    the field's zero set. Face orientation is kept. Vertices with ``|f|`` below
    1e-6 are nudged to the kept side so no cut vertex duplicates a mesh vertex.
    """
    f = np.where(np.abs(f) < 1e-6, 1e-6, f)
    inside = f > 0
    fi = inside[faces]
    n_in = fi.sum(axis=1)
    keep = faces[n_in == 3]
    cut = faces[(n_in == 1) | (n_in == 2)]
    if len(cut) == 0:
        out = keep
        new_vertices = np.zeros((0, 3))
    else:
        odd = np.where((n_in[(n_in == 1) | (n_in == 2)] == 1)[:, None], fi[(n_in == 1) | (n_in == 2)],
                       ~fi[(n_in == 1) | (n_in == 2)])
        k = np.argmax(odd, axis=1)  # the vertex alone on its side
        rows = np.arange(len(cut))[:, None]
        rolled = cut[rows, (k[:, None] + np.arange(3)[None]) % 3]  # (odd, next, next-next)
        a, b, c = rolled[:, 0], rolled[:, 1], rolled[:, 2]
        # Edges crossing the cut: (a, b) and (c, a).
        edges = np.sort(np.concatenate([np.stack([a, b], 1), np.stack([c, a], 1)]), axis=1)
        uniq, inv = unique_edges(edges, return_inverse=True)
        inv = inv.ravel()
        fa, fb = f[uniq[:, 0]], f[uniq[:, 1]]
        w = fa / (fa - fb)
        new_vertices = vertices[uniq[:, 0]] + w[:, None] * (vertices[uniq[:, 1]] - vertices[uniq[:, 0]])
        n = len(vertices)
        x_ab, x_ca = n + inv[:len(cut)], n + inv[len(cut):]
        single = n_in[(n_in == 1) | (n_in == 2)] == 1
        tri = np.stack([a, x_ab, x_ca], 1)[single]
        q1 = np.stack([x_ab, b, c], 1)[~single]
        q2 = np.stack([x_ab, c, x_ca], 1)[~single]
        out = np.vstack([keep, tri, q1, q2])
    all_vertices = np.vstack([vertices, new_vertices])
    used = np.unique(out)
    remap = np.full(len(all_vertices), -1)
    remap[used] = np.arange(len(used))
    return all_vertices[used], remap[out]


def check_rims(patch: trimesh.Trimesh, rims: tuple[np.ndarray, ...], axis: LimbAxis,
               min_distance_mm: float) -> None:
    """Raise :class:`StageError` when ``patch`` comes closer than ``min_distance_mm``
    to an open rim of the skin (it would lie over the rim's cap, off the skin)."""
    if not rims:
        return

    tree = cKDTree(patch.vertices)
    for k, rim in enumerate(rims):
        # Points along the rim's segments at most 1 mm apart.
        length = np.linalg.norm(rim[:, 1] - rim[:, 0], axis=1)
        steps = np.maximum(np.ceil(length), 1).astype(int)
        seg = np.repeat(np.arange(len(rim)), steps)
        frac = (np.arange(steps.sum()) - np.repeat(np.cumsum(steps) - steps, steps)) / np.repeat(steps, steps)
        points = rim[seg, 0] + frac[:, None] * (rim[seg, 1] - rim[seg, 0])
        dist, _ = tree.query(points, distance_upper_bound=min_distance_mm)
        if np.isfinite(dist).any():
            t = axis.coordinates(points)[:, 0] - axis.t_distal
            raise StageError(
                f"the splint region comes within {dist.min():.1f} mm of the scan's open rim {k + 1} "
                f"({length.sum():.0f} mm around, {t.min():.0f}-{t.max():.0f} mm from the distal end), where "
                f"there is no skin to rest on; keep it at least {min_distance_mm:.1f} mm away: move "
                f"--trim-distal/--trim-proximal or a --plane, or close that hole in the scan")


def _pieces(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    """``mesh.split(only_watertight=False)``: its connected pieces, each with its triangle and quad
    holes filled by trimesh; the fill (a search of the rims' cycles) is skipped where it finds
    nothing: on a piece whose rims are simple loops (each rim vertex on two rim edges) longer
    than four edges, the rims themselves are its only cycles."""
    pieces = mesh.split(only_watertight=False, repair=False)
    for piece in pieces:
        if len(piece.faces) >= 4 and _may_have_small_holes(piece):
            piece.fill_holes()
    return pieces


def _may_have_small_holes(mesh: trimesh.Trimesh) -> bool:
    """False when the edges used by one face of ``mesh`` are fewer than three or form simple loops of
    more than four edges (trimesh's ``fill_holes`` then adds nothing)."""
    edges = np.sort(np.asarray(mesh.faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    unique, counts = unique_edges(edges, return_counts=True)
    rim = unique[counts == 1]
    if len(rim) < 3:
        return False
    degree = np.bincount(rim.ravel())
    if np.any(degree[degree > 0] != 2):
        return True
    n = len(degree)
    _, label = connected_components(coo_matrix((np.ones(len(rim)), (rim[:, 0], rim[:, 1])), shape=(n, n)),
                                    directed=False)
    sizes = np.bincount(label[degree > 0])
    return bool(np.any((sizes > 0) & (sizes <= 4)))


def _wraps_axis(piece: trimesh.Trimesh, axis: LimbAxis) -> bool:
    tuv = axis.coordinates(piece.triangles_center)
    angle = np.arctan2(tuv[:, 2], tuv[:, 1])
    bins = np.floor((angle + np.pi) / (2 * np.pi) * WRAP_BINS).astype(int) % WRAP_BINS
    return np.unique(bins).size >= WRAP_MIN_FILLED


def _count_boundary_loops(mesh: trimesh.Trimesh) -> int:
    return len(Lattice(mesh.vertices, mesh.faces).boundary_loops)
