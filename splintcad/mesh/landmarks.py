"""Anatomical landmarks of a limb scan, from its cross-sections along the limb axis.

The skin is cut every ``SECTION_STEP_MM`` by planes perpendicular to the limb
axis (:mod:`splintcad.axis`); every closed curve of every section is a *loop*.
Loops of neighbouring sections whose extents overlap are one branch of the
limb, so the sections form a tree: where one loop splits distally into several,
the limb branches (a thumb, fingers, toes). From that tree and the perimeter
profile of the main branch:

- ``distal_end``: the skin point furthest along the axis distally.
- ``thumb_web``, ``thumb_tip``, ``thumb_base``, thumb direction: the most
  proximal branching in the distal half whose side branch is a narrow tube
  (under ``THUMB_MAX_PERIMETER_RATIO`` of the main loop) is the thumb; its
  direction is the line through its loops' centres, its web the gap between
  thumb and palm in the first section where they part, its base (CMC joint)
  ``WEB_TO_CMC_MM`` proximal of the web along the thumb.
- ``knuckles`` (MCP heads, a line across the hand): where the palm splits into
  fingers, ``WEB_TO_MCP_MM`` proximal of the finger webs; without fingers (a
  fist, a scan cut at the fingers) the palm's distal boundary.
- ``palmar_crease`` (distal palmar crease): over the MCP joints on the palmar
  side; the palmar side is the one the thumb rests on.
- ``wrist``: the distal edge of the narrowest stretch proximal of the hand.
- ``elbow``, ``joint``: where the centre line of the sections bends by more
  than ``JOINT_BEND_DEG`` between two straight stretches: an elbow on an arm
  with a hand, else an unnamed ``joint`` (elbow or knee).
- A leg on a foot: either side of a bend, the skin's own tube axis (the
  direction its normals are most nearly perpendicular to). Where a round leg
  meets, at ``FOOT_MIN_ANGLE_DEG`` or more, a flat foot (its dominant normal,
  sole and instep, along the leg; ``FOOT_MIN_LENGTH_MM`` across it), the
  leg's axis replaces the principal one (which runs along the foot or across
  the ankle) and, along it from the sole: ``ankle`` (malleoli level: where the
  leg's section, walking down from its narrowest, flares into heel and
  instep), ``heel`` (its back), ``toe_tip`` and ``knee`` (where the leg's
  centre line breaks into two straight lines, ``KNEE_MIN_MM`` or more above
  the ankle). Without toes seen (digits branching off the distal end) these
  are worth at most ``SHAPE_ONLY_CONFIDENCE``: a flexed elbow without a hand
  has the same shape. Without such a leg, toes seen at the distal end still
  name the bend an ``ankle``, with a low confidence.

Every landmark carries a position (mm, scan frame), its axial position ``t_mm``
from the distal end, a direction where one applies, a confidence in [0, 1]
(how much the geometry supports it: a crease estimated from the knuckles is
worth less than a branching seen in 15 sections) and the method used.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .axis import LimbAxis, profile
from .axis import sections as axis_sections

SECTION_STEP_MM = 2.0
MIN_LOOP_MM = 12.0  # section curves shorter than this are noise or a grazed tip
LINK_MM = 4.0  # loops of neighbouring sections whose curves run this close are one branch
THUMB_MAX_PERIMETER_RATIO = 0.6  # a thumb's section is at most this share of the palm's where they part
THUMB_MIN_LENGTH_MM = 15.0  # a thumb branch spans at least this along the axis
FINGER_SIMILAR_RATIO = 0.6  # loops of one section within this perimeter ratio are fingers side by side
WEB_TO_MCP_MM = 20.0  # finger webs lie about mid proximal phalanx, ~20 mm distal of the MCP joints
WEB_TO_CMC_MM = 45.0  # first metacarpal length: the thumb's web to its CMC joint
WRIST_PLATEAU = 1.02  # the wrist's stretch: sections within 2 % of the narrowest perimeter
HAND_SEARCH_MM = 130.0  # the wrist lies within this of the hand's widest section, proximally
JOINT_BEND_DEG = 20.0  # a bend of the centre line above this is a joint (elbow, knee, ankle)
JOINT_WINDOW_MM = 40.0  # centre-line directions are fitted over this length either side
JOINT_STRAIGHT_MM = 4.0  # ...where the centre line is this straight (RMS) on both sides
FOOT_MIN_ANGLE_DEG = 40.0  # at an ankle the leg's and the foot's own axes differ by this or more (about 90)
FOOT_MIN_LENGTH_MM = 150.0  # a foot runs at least this far across the leg (heel to toes; adults 220-290)
FOOT_MAX_HEIGHT_MM = 150.0  # ...and rises at most this from the sole to the bend (the ankle, about 70-110)
FOOT_MIN_ALIGN = 0.6  # the foot's dominant skin normal (sole, instep) lies within 53 degrees of the leg
SIDE_MIN_AREA = 0.08  # each side of a bend holds at least this share of the skin (else it is an end cap)
LEG_WINDOW_MM = 150.0  # the leg's own axis is fitted to its skin within this of the bend
TUBE_NORMAL_COS = 0.5  # skin whose normal is within 60 degrees of a tube's axis is no wall of it (caps, heel)
SHAPE_ONLY_CONFIDENCE = 0.5  # an ankle found without toes seen (by the foot's shape alone) is worth at most this
ANKLE_FLARE = 1.3  # below the malleoli the leg's section grows past this x its narrowest (heel and instep)
ANKLE_SEARCH_MM = (40.0, 220.0)  # the narrowest leg section lies this far above the sole
KNEE_MIN_MM = 200.0  # a knee lies at least this far above the ankle (tibia 350-450 mm)
KNEE_MIN_DEG = 12.0  # ...where the shank's and the thigh's centre lines meet at this or more
KNEE_MIN_STRETCH_MM = 60.0  # each line fitted over at least this much of the leg
KNEE_END_MM = 40.0  # ...short of the scan's proximal end by this (a cut or cap bends the centre line)


@dataclass(frozen=True, eq=False)
class Landmark:
    """One landmark. Positions in mm in the scan's frame; ``t_mm`` from the distal end."""

    name: str
    position: np.ndarray
    t_mm: float
    confidence: float
    method: str
    direction: np.ndarray | None = None

    def as_dict(self) -> dict:
        d = {"position": np.round(self.position, 3).tolist(), "t_mm": round(float(self.t_mm), 2) + 0.0,
             "confidence": round(float(self.confidence), 2), "method": self.method}
        if self.direction is not None:
            d["direction"] = np.round(self.direction, 4).tolist()
        return d


@dataclass(frozen=True, eq=False)
class Thumb:
    """The thumb as a tapered tube: base (CMC) to tip, radius at the web, its skin vertices."""

    base: np.ndarray
    web: np.ndarray
    tip: np.ndarray
    direction: np.ndarray  # unit, base -> tip
    radius_mm: float  # largest loop radius of the free thumb (perimeter / 2 pi)
    skin: np.ndarray  # indices of scan vertices on the thumb distal of the web


@dataclass(frozen=True, eq=False)
class Landmarks:
    """The landmarks found on a scan and what the hand (if any) looks like."""

    limb: str  # "upper", "lower" or "unknown"
    items: dict[str, Landmark]
    thumb: Thumb | None = None
    knuckle_direction: np.ndarray | None = None  # unit, across the hand, perpendicular to the axis' t
    palmar: np.ndarray | None = None  # unit, out of the palm
    notes: tuple[str, ...] = field(default=())
    # The leg's own axis when the scan is a leg on a foot (its principal axis runs along the foot or
    # across the ankle): ``t_mm`` are measured along it and the splint is cut square to it.
    axis: LimbAxis | None = None

    @property
    def hand(self) -> bool:
        return "knuckles" in self.items

    def __getitem__(self, name: str) -> Landmark:
        return self.items[name]

    def get(self, name: str) -> Landmark | None:
        return self.items.get(name)

    def as_dict(self) -> dict:
        d: dict = {"limb": self.limb, "hand": self.hand, "thumb": self.thumb is not None,
                   "landmarks": {k: v.as_dict() for k, v in self.items.items()}, "notes": list(self.notes)}
        if self.thumb is not None:
            d["thumb_radius_mm"] = round(self.thumb.radius_mm, 2)
        if self.palmar is not None:
            d["palmar"] = np.round(self.palmar, 4).tolist()
        if self.axis is not None:
            d["leg_axis"] = self.axis.as_dict()
        return d

    def summary(self) -> str:
        if not self.items:
            return "no landmarks found"
        return ", ".join(f"{k} {round(v.t_mm):d} mm ({v.confidence:.1f})" for k, v in self.items.items())


@dataclass(frozen=True, eq=False)
class Sections:
    """Every significant loop of every section. Per-loop arrays; ``t`` per section, mm."""

    t: np.ndarray  # (k,) section positions along the axis
    sec: np.ndarray  # (m,) section of each loop
    perimeter: np.ndarray  # (m,) mm
    centre: np.ndarray  # (m, 3) length-weighted centroid, (t, u, v) coordinates
    lo: np.ndarray  # (m, 2) min (u, v)
    hi: np.ndarray  # (m, 2) max (u, v)
    points: tuple[np.ndarray, ...]  # per loop (p, 3) segment midpoints, (t, u, v)
    branch: np.ndarray  # (m,) connected branch label (loops linked across sections)
    minor: np.ndarray  # (m,) half the loop's extent across its principal (long) direction, mm


def loop_sections(mesh: trimesh.Trimesh, axis: LimbAxis,
                  step_mm: float = SECTION_STEP_MM) -> tuple[Sections, np.ndarray]:
    """Cut ``mesh`` every ``step_mm`` along ``axis``; keep loops of ``MIN_LOOP_MM`` or more.

    Returns the sections and the links between loops: (p, 2) pairs (loop in a
    section, loop in the next proximal section) of one branch.
    """
    t, cuts = axis_sections(mesh, axis, step_mm)
    sec, per, cen, lo, hi, pts, minor = [], [], [], [], [], [], []
    for c in cuts:
        mids = axis.coordinates(c.segments.mean(axis=1))
        order = np.argsort(c.labels, kind="stable")
        bounds = np.searchsorted(c.labels[order], np.arange(len(c.loop_length) + 1))
        for j in np.flatnonzero(c.loop_length >= MIN_LOOP_MM):
            idx = order[bounds[j]:bounds[j + 1]]
            p, w = mids[idx], c.lengths[idx]
            sec.append(c.index)
            per.append(c.loop_length[j])
            cen.append(w @ p / w.sum())
            lo.append(p[:, 1:].min(axis=0))
            hi.append(p[:, 1:].max(axis=0))
            pts.append(p)
            uv = p[:, 1:] - p[:, 1:].mean(axis=0)
            _, _, vt = np.linalg.svd(uv, full_matrices=False)
            minor.append(0.5 * np.ptp(uv @ vt[-1]))
    sec_a = np.asarray(sec, int)
    lo_a, hi_a = np.asarray(lo).reshape(-1, 2), np.asarray(hi).reshape(-1, 2)
    # Link loops of neighbouring sections that run close to each other: most of one
    # loop's points lie within LINK_MM of the other (boxes alone would link a thumb
    # to the palm it lies against).
    pairs = []
    for k in range(len(t) - 1):
        a, b = np.flatnonzero(sec_a == k), np.flatnonzero(sec_a == k + 1)
        if len(a) == 0 or len(b) == 0:
            continue
        overlap = ((lo_a[a][:, None] <= hi_a[b][None] + LINK_MM)
                   & (lo_a[b][None] <= hi_a[a][:, None] + LINK_MM)).all(axis=-1)
        for ia, ib in zip(*np.nonzero(overlap)):
            pa, pb = pts[a[ia]][:, 1:], pts[b[ib]][:, 1:]
            da = cKDTree(pb).query(pa)[0]
            db = cKDTree(pa).query(pb)[0]
            if min(np.median(da), np.median(db)) < LINK_MM:
                pairs.append((a[ia], b[ib]))
    pairs_a = np.asarray(pairs, int).reshape(-1, 2)
    m = len(sec_a)
    graph = coo_matrix((np.ones(len(pairs_a)), (pairs_a[:, 0], pairs_a[:, 1])), shape=(m, m))
    _, branch = connected_components(graph, directed=False)
    return Sections(t, sec_a, np.asarray(per, float), np.asarray(cen).reshape(-1, 3), lo_a, hi_a,
                    tuple(pts), branch, np.asarray(minor, float)), pairs_a


def find_landmarks(mesh: trimesh.Trimesh, axis: LimbAxis) -> Landmarks:
    """The landmarks of a skin mesh (mm) with the limb axis ``axis``."""
    s, links = loop_sections(mesh, axis)
    items: dict[str, Landmark] = {}
    notes: list[str] = []
    v_tuv = axis.coordinates(mesh.vertices)
    tip_idx = int(np.argmin(v_tuv[:, 0]))
    items["distal_end"] = Landmark("distal_end", np.asarray(mesh.vertices[tip_idx], float),
                                   0.0, 1.0, "skin point furthest distally along the limb axis", -axis.direction)
    if len(s.sec) == 0:
        return Landmarks("unknown", items, notes=("no cross-section of the scan has a closed curve",))
    main = _main_loops(s)
    thumb_split = _find_thumb(s, links, main)
    thumb = None
    palmar = None
    knuckle_dir = None
    limb = "unknown"
    if thumb_split is not None:
        thumb, thumb_conf, thumb_note = _thumb(mesh, axis, s, v_tuv, *thumb_split)
        notes.append(thumb_note)
    if thumb is not None:
        limb = "upper"
        t0 = axis.t_distal
        for name, p, how in (("thumb_tip", thumb.tip, "furthest skin point along the thumb's centre line"),
                             ("thumb_web", thumb.web, "gap between thumb and palm where their sections part"),
                             ("thumb_base", thumb.base,
                              f"CMC joint: {WEB_TO_CMC_MM:g} mm (first metacarpal) proximal of the web along the thumb")):
            conf = thumb_conf * (0.5 if name == "thumb_base" else 1.0)
            items[name] = Landmark(name, p, float(axis.coordinates(p[None])[0, 0] - t0), conf, how,
                                   thumb.direction)
        hand = _hand(mesh, axis, s, main, v_tuv, thumb, thumb_split[1])
        if hand is not None:
            knuckles, knuckle_dir, palmar, crease, wrist = hand
            items.update({lm.name: lm for lm in (knuckles, crease, wrist) if lm is not None})
    toes = False
    if thumb is None:
        leg = _leg_axis(mesh, axis, _bends(s, main, axis, every=True))
        fingers = _finger_split(s)
        if leg is not None:
            toes = fingers is not None and s.t[fingers[0]] < axis.t_distal + 0.35 * axis.length_mm
            return _lower_limb(mesh, *leg, notes, toes)
        if fingers is not None and s.t[fingers[0]] < axis.t_distal + 0.35 * axis.length_mm:
            toes = True
            limb = "lower"
            notes.append(f"{len(fingers[1])} digits branch off the distal end but no thumb does: a foot")
    for t_joint, angle, point in _bends(s, main, axis):
        t_mm = float(t_joint - axis.t_distal)
        conf = float(np.clip((angle - JOINT_BEND_DEG) / 40.0 + 0.35, 0.3, 0.75))
        how = f"the sections' centre line bends by {angle:.0f} degrees"
        if limb == "upper":
            wrist = items.get("wrist")
            if wrist is None or t_mm > wrist.t_mm + 100:
                items["elbow"] = Landmark("elbow", point, t_mm, conf, how)
        elif toes:
            # Toes seen but no leg axis found (too short a leg to fit): the bend is the ankle, roughly.
            items["ankle"] = Landmark("ankle", point, t_mm, 0.5 * conf, how + " (leg rises from the foot; the "
                                                                           "leg's own axis was not found)")
        else:
            # No hand, no foot: a bend is a joint, but which one the geometry does not say.
            items["joint"] = Landmark("joint", point, t_mm, 0.5 * conf, how + "; elbow, knee or shoulder (no hand or foot "
                                                                            "seen to tell which)")
    return Landmarks(limb, items, thumb, knuckle_dir, palmar, tuple(notes))


def _main_loops(s: Sections) -> np.ndarray:
    """Per section, the index of its longest loop (-1 where a section has none)."""
    main = np.full(len(s.t), -1)
    order = np.lexsort((s.perimeter, s.sec))  # by section, then perimeter ascending
    main[s.sec[order]] = order  # the last write per section wins: its longest loop
    return main


def _children(links: np.ndarray, loop: int) -> np.ndarray:
    """Loops of the next distal section linked to ``loop``."""
    return links[links[:, 1] == loop, 0]


def _chain_distal(links: np.ndarray, start: int) -> list[int]:
    """Follow a branch distally from ``start`` while it stays one loop per section."""
    chain = [start]
    while True:
        nxt = _children(links, chain[-1])
        if len(nxt) != 1 or len(links[links[:, 1] == chain[-1]]) != 1:
            return chain
        # the child must have only this parent (no merge from another branch)
        if len(links[links[:, 0] == nxt[0]]) != 1:
            return chain
        chain.append(int(nxt[0]))


def _find_thumb(s: Sections, links: np.ndarray, main: np.ndarray) -> tuple[int, list[int], list[int]] | None:
    """(section of the split, thumb chain, palm chain) of the most proximal thumb-like branching."""
    distal_limit = np.median(s.t)
    splits = []
    for parent in range(len(s.sec)):
        kids = _children(links, parent)
        if len(kids) >= 2 and s.t[s.sec[parent]] <= distal_limit:
            splits.append(parent)
    # most proximal first
    for parent in sorted(splits, key=lambda p: -s.t[s.sec[p]]):
        kids = sorted(_children(links, parent), key=lambda k: -s.perimeter[k])
        big, small = kids[0], kids[1:]
        for k in small:
            if s.perimeter[k] > THUMB_MAX_PERIMETER_RATIO * s.perimeter[big]:
                continue  # similar loops side by side: fingers, not a thumb
            chain = _chain_distal(links, int(k))
            span = s.t[s.sec[chain[0]]] - s.t[s.sec[chain[-1]]]
            if span < THUMB_MIN_LENGTH_MM:
                continue
            per = s.perimeter[chain]
            if per.max() > 2.0 * np.median(per):  # grows like a palm, not a tube
                continue
            return int(s.sec[parent]), chain, _chain_distal(links, int(big))
    return None


def _thumb(mesh, axis, s: Sections, v_tuv, split_sec, chain, palm_chain):
    """The thumb from its chain of loops; with a confidence and a note."""
    centres = s.centre[chain]
    n = len(centres)
    core = centres[n // 8: n - n // 8] if n >= 8 else centres
    mid = core.mean(axis=0)
    _, _, vt = np.linalg.svd(core - mid)
    d = vt[0]
    if d[0] > 0:  # point from base to tip: distally, t decreasing
        d = -d
    radius = float(np.median(s.perimeter[chain]) / (2 * np.pi))
    # Oblique sections of a tube are ellipses: the true radius is their smaller half-axis.
    cos = abs(d[0])
    radius = float(radius * np.sqrt(2.0 / (1.0 + 1.0 / max(cos, 0.3) ** 2)))
    # Sections along a spread thumb are long slices: their narrow extent is the better radius.
    narrow = float(np.median(s.minor[chain]))
    if narrow < 0.7 * radius:
        radius = narrow
    # Web: midway between the thumb's and the palm's loops, in the first section where they part.
    first = chain[0]
    other = [j for j in np.flatnonzero(s.sec == s.sec[first]) if j != first]
    palm = max(other, key=lambda j: s.perimeter[j]) if other else palm_chain[0]
    a, b = s.points[first], s.points[palm]
    dist = np.linalg.norm(a[:, None, 1:] - b[None, :, 1:], axis=-1)
    i, j = np.unravel_index(np.argmin(dist), dist.shape)
    web_tuv = 0.5 * (a[i] + b[j])
    # Tip: the furthest skin point along the thumb among points near its centre line.
    rel = v_tuv - mid
    along = rel @ d
    off = np.linalg.norm(rel - np.outer(along, d), axis=1)
    chain_end = (centres[-1] - mid) @ d
    near = (off < 1.6 * radius) & (along < chain_end + 4.0 * radius)
    tip_tuv = v_tuv[near][np.argmax(along[near])]
    # Project the web on the thumb line for the base estimate.
    web_along = (web_tuv - mid) @ d
    base_tuv = mid + (web_along - WEB_TO_CMC_MM) * d
    skin = np.flatnonzero(near & (along > web_along))
    world = lambda p: axis.origin + p[0] * axis.direction + p[1] * axis.u + p[2] * axis.v
    d_world = d[0] * axis.direction + d[1] * axis.u + d[2] * axis.v
    span = s.t[s.sec[chain[0]]] - s.t[s.sec[chain[-1]]]
    conf = float(np.clip(0.5 + span / 80.0, 0.5, 0.9))
    thumb = Thumb(world(base_tuv), world(web_tuv), world(tip_tuv), d_world / np.linalg.norm(d_world),
                  radius, skin)
    note = (f"thumb: a tube of radius {radius:.1f} mm branching off {s.t[split_sec] - axis.t_distal:.0f} mm "
            f"from the distal end, seen in {len(chain)} sections")
    return thumb, conf, note


def _finger_split(s: Sections, exclude: np.ndarray | None = None) -> tuple[int, np.ndarray] | None:
    """(section, loops) of the most proximal section where the palm splits into >= 3 similar loops.

    ``exclude`` masks loops that are not fingers (the thumb's).
    """
    best = None
    for k in range(len(s.t)):
        loops = np.flatnonzero((s.sec == k) & (True if exclude is None else ~exclude))
        if len(loops) < 3:
            continue
        per = s.perimeter[loops]
        similar = loops[per >= FINGER_SIMILAR_RATIO * np.median(per)]
        similar = similar[s.perimeter[similar] <= 1.0 / FINGER_SIMILAR_RATIO * np.median(per)]
        if len(similar) >= 3 and (best is None or s.t[k] > s.t[best[0]]):
            # the fingers must be distal of something wider (the palm), not a scan's end
            best = (k, similar)
    return best


def _digit_split(s: Sections, exclude: np.ndarray, t_max: float) -> tuple[int, np.ndarray] | None:
    """(section, loops) of the most proximal section distal of ``t_max`` where the hand, without
    the ``exclude``d (thumb) loops, is in two or more pieces: the most proximal finger web."""
    keep = ~exclude & (s.t[s.sec] < t_max)
    counts = np.bincount(s.sec[keep], minlength=len(s.t))
    split = np.flatnonzero(counts >= 2)
    if len(split) == 0:
        return None
    k = int(split.max())
    return k, np.flatnonzero((s.sec == k) & keep)


def _hand(mesh, axis, s: Sections, main, v_tuv, thumb: Thumb, thumb_chain: list[int]):
    """Knuckle line, palmar side, distal palmar crease and wrist of a hand with ``thumb``."""
    t0 = axis.t_distal
    thumb_tuv = axis.coordinates(np.stack([thumb.web, thumb.tip, thumb.base]))
    t_web = thumb_tuv[0, 0]
    on_thumb = np.zeros(len(v_tuv), bool)
    on_thumb[thumb.skin] = True
    # Wrist: the distal edge of the narrowest stretch proximal of the hand's widest section.
    per = np.where(main >= 0, s.perimeter[np.maximum(main, 0)], 0.0)
    hand_sec = np.flatnonzero((s.t >= t_web - 5) & (s.t <= t_web + HAND_SEARCH_MM) & (per > 0))
    if len(hand_sec) == 0:
        return None
    widest = hand_sec[np.argmax(per[hand_sec])]
    window = np.flatnonzero((s.t > s.t[widest]) & (s.t <= s.t[widest] + HAND_SEARCH_MM) & (per > 0))
    if len(window) < 3:
        return None
    narrow = window[np.argmin(per[window])]
    plateau = window[(per[window] <= WRIST_PLATEAU * per[narrow]) & (s.t[window] <= s.t[narrow])]
    wrist_sec = int(plateau.min())
    wrist_t = float(s.t[wrist_sec])
    drop = 1 - per[narrow] / per[widest]
    wrist_conf = float(np.clip(drop * 2.5, 0.2, 0.85))
    wrist = Landmark("wrist", axis.point(wrist_t) if main[wrist_sec] < 0 else _world(axis, s.centre[main[wrist_sec]]),
                     wrist_t - t0, wrist_conf,
                     f"distal edge of the narrowest stretch proximal of the hand (perimeter "
                     f"{per[narrow]:.0f} mm against {per[widest]:.0f} mm at the widest hand section)",
                     axis.direction.copy())
    # Palm: skin between the distal end and the wrist, off the thumb.
    palm_mask = (v_tuv[:, 0] < wrist_t) & ~on_thumb
    rel = v_tuv - axis.coordinates(thumb.base[None])[0]
    dt = axis.coordinates(thumb.base[None] + thumb.direction[None])[0] - axis.coordinates(thumb.base[None])[0]
    along = rel @ dt
    off = np.linalg.norm(rel - np.outer(along, dt), axis=1)
    palm_mask &= ~((off < 1.8 * thumb.radius_mm) & (along > 0))
    palm = v_tuv[palm_mask]
    # Width direction of the palm (in u, v): principal direction of its skin at mid-palm.
    mid_t = 0.5 * (wrist_t + palm[:, 0].min())
    band = palm[np.abs(palm[:, 0] - mid_t) < 10]
    c = band[:, 1:].mean(axis=0)
    _, _, vt = np.linalg.svd(band[:, 1:] - c)
    width_dir = vt[0]
    thumb_side = thumb_tuv[0, 1:] - c
    if width_dir @ thumb_side < 0:
        width_dir = -width_dir  # towards the thumb: radial
    normal = np.array([-width_dir[1], width_dir[0]])
    if normal @ thumb_side < 0:
        normal = -normal  # the thumb rests palmar of the palm's plane
    palmar_lean = abs(normal @ thumb_side) / (np.linalg.norm(thumb_side) + 1e-9)
    palmar = normal[0] * axis.u + normal[1] * axis.v
    # Knuckles: from the finger webs if the palm splits into fingers, else the palm's distal boundary.
    thumb_loops = np.zeros(len(s.sec), bool)
    thumb_loops[list(thumb_chain)] = True
    fingers = _digit_split(s, thumb_loops, t_web)
    across = (palm[:, 1:] - c) @ width_dir
    if fingers is not None:
        k, loops = fingers
        # Each finger's web: the most proximal section in which its loop is separate.
        u_f = (s.centre[loops][:, 1:] - c) @ width_dir
        t_f = np.full(len(loops), s.t[k])
        slope = 0.0
        if len(loops) >= 2 and np.ptp(u_f) > 1:
            slope = float(np.polyfit(u_f, t_f, 1)[0])
        t_k = float(s.t[k] + WEB_TO_MCP_MM)
        conf = 0.75
        how = (f"the hand parts into {len(loops)} (fingers, or groups of fingers held together) "
               f"{s.t[k] - t0:.0f} mm from the distal end; MCP heads {WEB_TO_MCP_MM:g} mm proximal of that web")
    else:
        lo, hi = np.percentile(across, [10, 90])
        bins = np.linspace(lo, hi, 9)
        idx = np.digitize(across, bins) - 1
        ok = (idx >= 0) & (idx < 8)
        tmin = np.full(8, np.nan)
        np.fmin.at(tmin, idx[ok], palm[ok, 0])
        centres = 0.5 * (bins[1:] + bins[:-1])
        good = np.isfinite(tmin)
        slope, icpt = np.polyfit(centres[good], tmin[good], 1)
        t_k = float(icpt)
        slope = float(slope)
        conf = 0.45
        how = ("no fingers found: MCP heads at the palm's distal boundary (right for a fist or a scan "
               "cut at the fingers), fitted across the palm")
    knuckle_dir_tuv = np.array([slope, width_dir[0], width_dir[1]])
    knuckle_dir_tuv /= np.linalg.norm(knuckle_dir_tuv)
    k_dir = knuckle_dir_tuv[0] * axis.direction + knuckle_dir_tuv[1] * axis.u + knuckle_dir_tuv[2] * axis.v
    k_centre = np.array([t_k, c[0], c[1]])
    knuckles = Landmark("knuckles", _world(axis, k_centre), t_k - t0, conf, how, k_dir)
    # Distal palmar crease: over the MCP joints, on the palmar skin.
    near_k = palm[np.abs(palm[:, 0] - t_k) < 4]
    crease = None
    if len(near_k):
        depth = (near_k[:, 1:] - c) @ normal
        p = near_k[np.argmax(depth)]
        crease = Landmark("palmar_crease", _world(axis, np.array([t_k, *p[1:]])), t_k - t0,
                          conf * float(np.clip(palmar_lean * 1.5, 0.3, 0.8)),
                          "distal palmar crease over the MCP heads on the palmar skin (palmar side: the one "
                          "the thumb rests on); creases themselves are below scan resolution", k_dir)
    return knuckles, k_dir, palmar, crease, wrist


def _world(axis: LimbAxis, tuv: np.ndarray) -> np.ndarray:
    return axis.origin + tuv[0] * axis.direction + tuv[1] * axis.u + tuv[2] * axis.v


def _bends(s: Sections, main: np.ndarray, axis: LimbAxis,
           every: bool = False) -> list[tuple[float, float, np.ndarray]]:
    """(t, bend angle in degrees, centre point) of the sharpest bend of the main branch's centre line,
    or with ``every`` of each bend (sharpest first, ``2 x JOINT_WINDOW_MM`` apart at least).

    Only body sections count (main loop at least half the median perimeter), at
    least ``JOINT_WINDOW_MM`` from either end of the scan, and only where the
    centre line is straight (RMS under ``JOINT_STRAIGHT_MM``) on both sides.
    """
    k = np.flatnonzero(main >= 0)
    return _centre_bends(s.t[k], s.centre[main[k]], s.perimeter[main[k]], axis, every)


def _centre_bends(t: np.ndarray, cen: np.ndarray, per: np.ndarray, axis: LimbAxis,
                  every: bool = False) -> list[tuple[float, float, np.ndarray]]:
    """:func:`_bends` of a centre line given as section positions ``t``, centres (t, u, v) and perimeters."""
    if len(t) < 10:
        return []
    body = per >= 0.5 * np.median(per)
    t, cen = t[body], cen[body]
    found = []
    for i in range(len(t)):
        if t[i] - axis.t_distal < JOINT_WINDOW_MM or axis.t_proximal - t[i] < JOINT_WINDOW_MM:
            continue
        lo = (t >= t[i] - JOINT_WINDOW_MM) & (t < t[i])
        hi = (t > t[i]) & (t <= t[i] + JOINT_WINDOW_MM)
        if lo.sum() < 8 or hi.sum() < 8:
            continue
        (d1, r1), (d2, r2) = _line_fit(cen[lo]), _line_fit(cen[hi])
        if max(r1, r2) > JOINT_STRAIGHT_MM:
            continue
        angle = float(np.degrees(np.arccos(np.clip(abs(d1 @ d2), -1, 1))))
        if angle > JOINT_BEND_DEG:
            found.append((float(t[i]), angle, _world(axis, cen[i])))
    found.sort(key=lambda b: -b[1])
    kept: list[tuple[float, float, np.ndarray]] = []
    for b in found:
        if all(abs(b[0] - c[0]) >= 2 * JOINT_WINDOW_MM for c in kept):
            kept.append(b)
    return kept if every else kept[:1]


def _line_fit(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Direction of the best line through ``points`` and the RMS distance from it, mm."""
    c = points.mean(axis=0)
    _, sv, vt = np.linalg.svd(points - c, full_matrices=False)
    return vt[0], float(np.sqrt((sv[1:] ** 2).sum() / len(points)))


def _knee(t: np.ndarray, cen: np.ndarray, t_ankle: float) -> tuple[float, float, np.ndarray] | None:
    """(t, angle in degrees, (t, u, v) point) of the knee: the best break of the leg's centre line
    (sections' centres ``cen`` at ``t``, mm) into two straight lines, if they meet at ``KNEE_MIN_DEG``
    or more and two lines fit it much better than one; else None."""
    leg = (t > t_ankle + 40.0) & (t < t[-1] - KNEE_END_MM)  # above the foot's flare, short of the scan's end
    t, cen = t[leg], cen[leg]
    if len(t) < 10 or t[-1] - t[0] < 2 * KNEE_MIN_STRETCH_MM:
        return None
    one = _line_fit(cen)[1]
    best = None
    for i in range(len(t)):
        if t[i] < max(t_ankle + KNEE_MIN_MM, t[0] + KNEE_MIN_STRETCH_MM) or t[i] > t[-1] - KNEE_MIN_STRETCH_MM:
            continue
        (d1, r1), (d2, r2) = _line_fit(cen[t <= t[i]]), _line_fit(cen[t >= t[i]])
        rms = float(np.hypot(r1, r2))
        if best is None or rms < best[0]:
            best = (rms, i, d1, d2)
    if best is None:
        return None
    rms, i, d1, d2 = best
    angle = float(np.degrees(np.arccos(min(1.0, abs(d1 @ d2)))))
    if angle < KNEE_MIN_DEG or rms > 0.5 * one:
        return None
    # The knee: where the two lines come closest (the shank's and the thigh's axes meet).
    c1, c2 = cen[t <= t[i]].mean(axis=0), cen[t >= t[i]].mean(axis=0)
    a, b = np.linalg.lstsq(np.stack([d1, -d2], axis=1), c2 - c1, rcond=None)[0]
    point = 0.5 * (c1 + a * d1 + c2 + b * d2)
    return float(point[0]), angle, point


def _normal_tensor(normals: np.ndarray, areas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and eigenvectors (columns) of the area-weighted skin normals' tensor."""
    n = normals * np.sqrt(areas / areas.sum())[:, None]
    return np.linalg.eigh(n.T @ n)


def _tube_axis(normals: np.ndarray, areas: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The axis of the tube the skin ``normals`` mostly belong to: the direction they are most
    nearly perpendicular to, refitted to the walls alone (normals under ``TUBE_NORMAL_COS`` from it)."""
    d = start
    for _ in range(6):
        wall = np.abs(normals @ d) < TUBE_NORMAL_COS
        if wall.sum() < 10:
            break
        d = _normal_tensor(normals[wall], areas[wall])[1][:, 0]
    return d


def _leg_axis(mesh: trimesh.Trimesh, axis: LimbAxis, bends) -> tuple[LimbAxis, dict] | None:
    """The leg's own axis if a bend of the scan joins a round leg to a flat foot at an angle, else None.

    Either side of each bend (split square to the principal axis), the skin's
    own tube axis (:func:`_tube_axis`). At an ankle they meet at
    ``FOOT_MIN_ANGLE_DEG`` or more, the foot's dominant normal (sole and
    instep) runs along the leg, the foot spans ``FOOT_MIN_LENGTH_MM`` across
    the leg, and no other such bend lies on the foot's side. The best
    (alignment x flatness) wins.
    """
    n, area, centres = mesh.face_normals, mesh.area_faces, mesh.triangles_center
    t = axis.coordinates(centres)[:, 0]
    total = area.sum()
    cands, joints = [], []
    for t_b, angle, point in bends:
        sides = (t < t_b, t >= t_b)
        if min(area[sides[0]].sum(), area[sides[1]].sum()) < SIDE_MIN_AREA * total:
            continue
        near = np.abs(t - t_b) < LEG_WINDOW_MM
        tubes = [_tube_axis(n[sd & near], area[sd & near], _normal_tensor(n[sd & near], area[sd & near])[1][:, 0])
                 for sd in sides]
        between = float(np.degrees(np.arccos(min(1.0, abs(tubes[0] @ tubes[1])))))
        if between < FOOT_MIN_ANGLE_DEG:
            continue
        joints.append(t_b)
        for leg, foot in ((0, 1), (1, 0)):
            d = tubes[leg]
            if (area[sides[leg]] @ centres[sides[leg]] - area[sides[leg]].sum() * point) @ d < 0:
                d = -d  # towards the leg
            # The foot: the skin beyond the bend along the leg's axis (a split square to the principal
            # axis would give it a slice of the leg too when that axis runs across the ankle).
            below = ((centres - point) @ d < 0) & sides[foot]
            if area[below].sum() < SIDE_MIN_AREA * total:
                continue
            w, vecs = _normal_tensor(n[below], area[below])
            align, flat = abs(vecs[:, 2] @ d), w[2] - w[1]
            fp = centres[below]
            across = fp - np.outer(fp @ d, d)
            across -= across.mean(axis=0)
            f = np.linalg.svd(across, full_matrices=False)[2][0]
            length = float(np.ptp(across @ f))
            height = float(np.ptp(fp @ d))
            if align < FOOT_MIN_ALIGN or length < FOOT_MIN_LENGTH_MM or height > FOOT_MAX_HEIGHT_MM:
                continue
            cands.append((align * flat, t_b, angle, between, leg, d, f, (sides[leg], below), length, align, height))
    if not cands:
        return None
    # A foot is an end: no other joint (segments meeting at an angle) on its side.
    ends = [c for c in cands if not any(o != c[1] and (o < c[1]) == (c[4] == 1) for o in joints)]
    if not ends:
        return None
    score, t_b, angle, between, leg, d, f, sides, length, align, height = max(ends, key=lambda c: c[0])
    leg_c = area[sides[0]] @ centres[sides[0]] / area[sides[0]].sum()
    foot_c = area[sides[1]] @ centres[sides[1]] / area[sides[1]].sum()
    f = f - (f @ d) * d
    f /= np.linalg.norm(f)
    if (foot_c - leg_c) @ f < 0:
        f = -f  # towards the toes: the foot reaches further forwards than back (heel)
    tv = mesh.vertices @ d - leg_c @ d
    leg_axis = LimbAxis(leg_c, d, f, np.cross(d, f), float(tv.min()), float(tv.max()))
    facts = {"bend_deg": round(between, 1), "alignment": round(float(align), 2), "flatness": round(float(score / align), 2),
             "foot_length_mm": round(length, 1), "foot_height_mm": round(height, 1), "foot_side": "distal" if leg == 1 else "proximal"}
    return leg_axis, facts


def _lower_limb(mesh: trimesh.Trimesh, axis: LimbAxis, facts: dict, notes: list[str], toes: bool) -> Landmarks:
    """Landmarks of a leg on a foot, along the leg's own ``axis`` (t from the sole): the ankle
    (malleoli level), heel, toe tip and the knee if the scan reaches it.

    Without ``toes`` seen (digits branching off the distal end) the foot is told by
    its shape alone, which a flexed elbow without a hand can share: the ankle's
    confidence is then at most ``SHAPE_ONLY_CONFIDENCE``."""
    v = np.asarray(mesh.vertices, float)
    tuv = axis.coordinates(v)
    t0 = axis.t_distal
    items: dict[str, Landmark] = {}
    low = int(np.argmin(tuv[:, 0]))
    items["distal_end"] = Landmark("distal_end", v[low], 0.0, 1.0, "lowest skin point along the leg's axis (the sole)",
                                   -axis.direction)
    notes = [*notes, (f"a leg on a foot: the leg's own axis meets the foot's at {facts['bend_deg']:.0f} degrees, the "
                      f"foot spans {facts['foot_length_mm']:.0f} mm across it; t measured up the leg from the sole")]
    prof = profile(mesh, axis)
    per = prof.perimeter_mm
    ok = per > 0
    top = axis.t_proximal - 10.0
    lo, hi = t0 + ANKLE_SEARCH_MM[0], min(t0 + ANKLE_SEARCH_MM[1], top)
    search = np.flatnonzero(ok & (prof.t >= lo) & (prof.t <= hi))
    if len(search) == 0:
        notes.append("no section of the leg above the foot to find the ankle in")
        return Landmarks("lower", items, notes=tuple(notes), axis=axis)
    narrow = search[np.argmin(per[search])]
    below = np.flatnonzero(ok & (prof.t < prof.t[narrow]) & (per > ANKLE_FLARE * per[narrow]))
    if len(below) == 0:
        notes.append("the leg does not widen into a foot along its axis: no ankle")
        return Landmarks("lower", items, notes=tuple(notes), axis=axis)
    k = int(below.max())
    t_ankle = float(prof.t[k])
    sharp = float(np.clip((per[k] - per[narrow]) / per[narrow], 0.0, 1.0))
    conf = float(np.clip(0.35 + 0.5 * facts["alignment"] * sharp + 0.15 * (facts["bend_deg"] > 60), 0.3, 0.8))
    if not toes:
        conf = min(conf, SHAPE_ONLY_CONFIDENCE)
        notes.append("no toes seen: the foot is told by its shape alone (a flexed elbow without a hand looks alike)")
    above = ok & (prof.t > t_ankle + 10.0) & (prof.t < t_ankle + 40.0)
    centre = prof.centre[above].mean(axis=0) if above.any() else axis.point(t_ankle)
    centre = centre + (t_ankle - (centre - axis.origin) @ axis.direction) * axis.direction
    items["ankle"] = Landmark("ankle", centre, t_ankle - t0, conf,
                              f"malleoli level: where the leg's section, walking down from its narrowest "
                              f"({per[narrow]:.0f} mm around, {prof.t[narrow] - t0:.0f} mm above the sole), grows "
                              f"past {ANKLE_FLARE:g} x into heel and instep", axis.direction.copy())
    foot = tuv[:, 0] < t_ankle
    if foot.any():
        i = np.flatnonzero(foot)[np.argmin(tuv[foot, 1])]
        cap = 1.0 if toes else SHAPE_ONLY_CONFIDENCE
        items["heel"] = Landmark("heel", v[i], float(tuv[i, 0] - t0), min(0.6, cap),
                                 "the heel's back: the skin point below the ankle furthest behind the leg, away "
                                 "from the toes", -axis.u)
        j = np.flatnonzero(foot)[np.argmax(tuv[foot, 1])]
        items["toe_tip"] = Landmark("toe_tip", v[j], float(tuv[j, 0] - t0), min(0.7, cap),
                                    "the skin point below the ankle furthest forwards (the foot's direction)", axis.u)
    knee = _knee(prof.t[ok], axis.coordinates(prof.centre[ok]), t_ankle)
    if knee is not None:
        t_k, angle, point = knee
        items["knee"] = Landmark("knee", _world(axis, point), t_k - t0,
                                 float(np.clip((angle - KNEE_MIN_DEG) / 30.0 + 0.45, 0.45, 0.8)),
                                 f"the leg's centre line (its sections' centres) turns by {angle:.0f} degrees "
                                 f"{t_k - t_ankle:.0f} mm above the ankle: the shank's and the thigh's lines meet")
    else:
        notes.append(f"no knee: the scan reaches {axis.t_proximal - t_ankle:.0f} mm above the ankle and the leg's "
                     f"centre line does not turn (by {KNEE_MIN_DEG:g} degrees or more) {KNEE_MIN_MM:g} mm or more "
                     f"above it")
    return Landmarks("lower", items, notes=tuple(notes), axis=axis)
