"""Synthetic limbs, generated, not read: the built-in example (:func:`example`, a forearm with hand)
and the limbs the tests know the landmarks of.

The forearm (:func:`forearm`) is a closed tube about 200 mm long with elliptic cross-sections of about
55 x 40 mm at the wrist growing to about 75 x 60 mm proximally (muscle bulk),
a flattened ulnar side for mild asymmetry, a slight bend, smooth bumps and
scan-like noise of about 0.1 mm, and rounded end caps. Like a real scan it is
not aligned with the coordinate axes (the limb axis is tilted by ``TILT``).
Deterministic for a seed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import trimesh

from .lattice import Lattice

# The limb axis is rotated 20 degrees about z, then 15 degrees about y.
TILT = trimesh.transformations.concatenate_matrices(
    trimesh.transformations.rotation_matrix(np.radians(15), [0, 1, 0]),
    trimesh.transformations.rotation_matrix(np.radians(20), [0, 0, 1]))


def forearm(length_mm: float = 200.0, wrist_mm: tuple[float, float] = (55.0, 40.0),
            proximal_mm: tuple[float, float] = (75.0, 60.0), step_mm: float = 2.0,
            noise_mm: float = 0.1, seed: int = 0, tilt: bool = True) -> trimesh.Trimesh:
    """A closed, outward-wound forearm skin mesh in mm, wrist (distal) end at the origin.

    Args:
        length_mm: wrist-to-elbow length of the tube (caps add a few mm).
        wrist_mm, proximal_mm: full width x depth of the cross-section ellipse
            at the wrist and at the proximal end.
        step_mm: approximate triangle edge length.
        noise_mm: standard deviation of the per-vertex scanner noise.
        seed: seed of the bumps and noise.
        tilt: tilt the limb by ``TILT``; untilted, the limb runs along +x from the wrist.
    """
    rng = np.random.default_rng(seed)
    n_rings = int(np.ceil(length_mm / step_mm)) + 1
    n_around = int(np.ceil(np.pi * max(proximal_mm) / step_mm))
    s = np.linspace(0.0, 1.0, n_rings)[:, None]  # 0 = wrist, 1 = elbow end
    theta = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)[None, :]

    # Forearm bulk grows quickly past mid-forearm: ease the semi-axes in.
    ease = s**1.6
    a = 0.5 * (wrist_mm[0] + (proximal_mm[0] - wrist_mm[0]) * ease)  # half width (y)
    b = 0.5 * (wrist_mm[1] + (proximal_mm[1] - wrist_mm[1]) * ease)  # half depth (z)
    # Asymmetry: the ulnar side (negative y) is flatter; the dorsal side bulges.
    shape = 1.0 - 0.05 * np.clip(-np.cos(theta), 0, None) ** 2 + 0.03 * np.sin(theta) * s
    # Smooth bumps: a few low-frequency waves with seeded phases, about 0.5 mm.
    bumps = np.zeros((n_rings, n_around))
    for k_axial, k_around in ((2, 3), (3, 2), (5, 4)):
        phase = rng.uniform(0, 2 * np.pi, size=2)
        bumps += 0.25 * np.sin(k_axial * np.pi * s + phase[0]) * np.cos(k_around * theta + phase[1])
    radial = shape + bumps / (0.5 * (a + b))
    y = a * np.cos(theta) * radial
    z = b * np.sin(theta) * radial
    x = np.broadcast_to(s * length_mm, y.shape)
    # A slight bend: the limb axis sags 4 mm at mid-length.
    z = z - 16.0 * s * (1 - s)
    ring = np.stack([x, y, z], axis=-1)
    ring += rng.normal(0.0, noise_mm, size=ring.shape)

    # Rounded end caps: rings shrinking on a quarter ellipse towards a pole, so
    # cap triangles are as small as the side's (long fan triangles slow down
    # every spatial query downstream).
    n_cap = max(int(np.ceil(0.5 * np.pi * 0.35 * float(b[0, 0]) / step_mm)), 3)
    phi = np.linspace(0, 0.5 * np.pi, n_cap + 1)[1:-1]
    distal = _cap_rings(ring[0], phi, -0.35 * float(b[0, 0]))[::-1]
    proximal = _cap_rings(ring[-1], phi, 0.35 * float(b[-1, 0]))
    grid = np.concatenate([distal, ring, proximal])
    n_grid = len(grid)
    poles = np.array([distal[0].mean(axis=0) - [0.35 * float(b[0, 0]) * 0.1, 0, 0],
                      proximal[-1].mean(axis=0) + [0.35 * float(b[-1, 0]) * 0.1, 0, 0]])
    vertices = np.vstack([grid.reshape(-1, 3), poles])
    i = np.arange(n_grid - 1)[:, None] * n_around
    j = np.arange(n_around)[None, :]
    j1 = (j + 1) % n_around
    v00, v01, v10, v11 = i + j, i + j1, i + n_around + j, i + n_around + j1
    # Winding: (axial, around) ordered so normals point outward.
    side = np.concatenate([np.stack([v00, v11, v10], -1).reshape(-1, 3),
                           np.stack([v00, v01, v11], -1).reshape(-1, 3)])
    rim = np.arange(n_around)
    nxt = np.roll(rim, -1)
    last = (n_grid - 1) * n_around + rim
    c0, c1 = n_grid * n_around, n_grid * n_around + 1
    distal_cap = np.stack([np.full(n_around, c0), rim[nxt], rim], -1)
    proximal_cap = np.stack([np.full(n_around, c1), last, last[nxt]], -1)
    faces = np.vstack([side, distal_cap, proximal_cap])
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    assert mesh.is_winding_consistent and mesh.volume > 0, "synthetic forearm winding"
    if not tilt:
        return mesh
    # Tilted as a scanner would leave it; axis-aligned input also runs MeshLab's
    # distance-field resampling 4x slower (measured: 14 s against 3.6 s).
    mesh.apply_transform(TILT)
    return mesh


# The synthetic hand, in the untilted frame of :func:`forearm` (x from the wrist
# at 0 towards the elbow, y across the palm with the thumb at +y, z dorsal).
# Lengths in mm, chosen near adult means: palm 100 mm from wrist to the finger
# webs, knuckles (MCP joints) 20 mm proximal of the webs, four finger stubs, a
# thumb of 65 mm from its CMC joint (inside the thenar eminence) to its tip,
# pointing distally, radially and palmarly (-z).
HAND_PALM_SPHERES = (((-12.0, -15.0, 0.0), 15.0), ((-12.0, 15.0, 0.0), 15.0),
                     ((-88.0, -26.0, 0.0), 12.0), ((-88.0, 26.0, 0.0), 12.0))
HAND_MCP_X = -80.0  # knuckle line (MCP joint centres), 20 mm proximal of the webs at x = -100
HAND_FINGER_Y = (-22.5, -7.5, 7.5, 22.5)
HAND_FINGER_RADIUS = 6.0
HAND_FINGER_TIP_X = -125.0
HAND_THUMB_CMC = (-8.0, 18.0, -6.0)
HAND_THUMB_TIP = (-96.0, 60.0, -30.0)
HAND_THUMB_RADII = (11.0, 8.0)  # at the CMC and at the tip


@dataclass(frozen=True)
class SyntheticHand:
    """A forearm-with-hand skin mesh and its ground truth, in the mesh's (tilted) frame, mm.

    ``truth`` maps a landmark name (``distal_end``, ``wrist``, ``knuckles``,
    ``thumb_base``, ``thumb_tip``, ``thumb_web``) to its position; ``thumb_direction``
    (unit, from the CMC joint towards the tip), ``limb_direction`` (unit,
    distal -> proximal) and ``palmar`` (unit, out of the palm) are directions.
    ``thumb_skin`` is a boolean mask of the mesh vertices on the thumb distal of
    the web (the skin a thumb opening must keep clear of).
    """

    mesh: trimesh.Trimesh
    truth: dict[str, np.ndarray]
    thumb_skin: np.ndarray


def forearm_with_hand(seed: int = 0, step_mm: float = 2.0) -> SyntheticHand:
    """The synthetic forearm of :func:`forearm` with a palm, finger stubs and a thumb.

    Built as the union (manifold3d, exact and deterministic) of the forearm
    tube, the palm (convex hull of four spheres), four finger capsules and a
    tapered thumb capsule, refined to ``step_mm`` edges, then tilted by
    ``TILT``. The ground truth comes from the construction: the wrist is the
    tube's distal end, the knuckles the MCP line, the thumb base its CMC
    centre, the web the distal-most point of the seam where the thumb leaves
    the palm.
    """
    import manifold3d as mf

    tube = forearm(seed=seed, step_mm=step_mm, tilt=False)
    parts = [mf.Manifold(mf.Mesh(vert_properties=np.asarray(tube.vertices, np.float32),
                                 tri_verts=np.asarray(tube.faces, np.uint32)))]
    segments = 48

    def ball(centre, radius):
        return mf.Manifold.sphere(radius, segments).translate(tuple(float(c) for c in centre))

    # Hulls have long flat triangles: refine each part (not the finished tube).
    parts.append(mf.Manifold.batch_hull([ball(c, r) for c, r in HAND_PALM_SPHERES]).refine_to_length(step_mm))
    for y in HAND_FINGER_Y:
        parts.append(mf.Manifold.batch_hull([ball((HAND_MCP_X, y, 0.0), HAND_FINGER_RADIUS),
                                             ball((HAND_FINGER_TIP_X, y, 0.0), HAND_FINGER_RADIUS)])
                     .refine_to_length(step_mm))
    thumb = mf.Manifold.batch_hull([ball(HAND_THUMB_CMC, HAND_THUMB_RADII[0]),
                                    ball(HAND_THUMB_TIP, HAND_THUMB_RADII[1])]).refine_to_length(step_mm)
    rest = mf.Manifold.batch_boolean(parts, mf.OpType.Add)
    thumb = thumb.as_original()  # its triangles keep this id through the union
    out = (rest + thumb).to_mesh()
    run_ids = np.asarray(out.run_original_id)
    run_index = np.asarray(out.run_index)
    from_thumb = np.zeros(len(out.tri_verts), bool)
    for k in np.flatnonzero(run_ids == thumb.original_id()):
        from_thumb[run_index[k] // 3:run_index[k + 1] // 3] = True  # run_index counts vertex slots
    mesh = trimesh.Trimesh(np.asarray(out.vert_properties[:, :3], float), np.asarray(out.tri_verts), process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, "synthetic hand"

    # Ground truth from the construction (untilted frame).
    cmc, tip = np.asarray(HAND_THUMB_CMC), np.asarray(HAND_THUMB_TIP)
    axis_t = (tip - cmc) / np.linalg.norm(tip - cmc)
    v = np.asarray(mesh.vertices)
    on_thumb = np.zeros(len(v), bool)
    on_thumb[mesh.faces[from_thumb].ravel()] = True
    on_rest = np.zeros(len(v), bool)
    on_rest[mesh.faces[~from_thumb].ravel()] = True
    seam = on_thumb & on_rest  # where the thumb leaves the palm
    along = (v - cmc) @ axis_t
    web = v[seam][np.argmax(along[seam])]
    thumb_skin = on_thumb & ~on_rest & (along > (web - cmc) @ axis_t)
    fingertips = np.array([HAND_FINGER_TIP_X - HAND_FINGER_RADIUS, 0.0, 0.0])
    truth = {
        "distal_end": fingertips,
        "wrist": np.array([0.0, 0.0, 0.0]),
        "knuckles": np.array([HAND_MCP_X, 0.0, 0.0]),
        "thumb_base": cmc,
        "thumb_tip": tip + HAND_THUMB_RADII[1] * axis_t,
        "thumb_web": web,
    }
    rot = TILT[:3, :3]
    mesh.apply_transform(TILT)
    truth = {k: trimesh.transform_points(p[None], TILT)[0] for k, p in truth.items()}
    truth["thumb_direction"] = rot @ axis_t
    truth["limb_direction"] = rot @ np.array([1.0, 0.0, 0.0])
    truth["palmar"] = rot @ np.array([0.0, 0.0, -1.0])
    return SyntheticHand(mesh, truth, thumb_skin)


# The synthetic leg, untilted: x up the leg from the ankle (malleoli level) at 0,
# y across (medial +y), z forwards (towards the toes). Lengths in mm near adult
# means: sole 70 mm below the malleoli, heel 50 mm behind the leg's axis, foot
# 250 mm from heel to toes, a 300 mm shank from the ankle, optionally a knee
# flexed by LEG_KNEE_FLEXION_DEG and a 150 mm stretch of thigh.
LEG_SHANK_MM = 300.0
LEG_ANKLE_MM = (62.0, 66.0)  # shank width x depth at the ankle
LEG_CALF_MM = (100.0, 108.0)  # ... at its proximal end
LEG_FOOT_SPHERES = (((-42.0, 0.0, -22.0), 28.0),  # heel (calcaneus): bottom at -70, back at -50
                    ((-8.0, 0.0, 18.0), 30.0),  # instep (talus, navicular)
                    ((-57.0, 30.0, 135.0), 13.0), ((-57.0, -32.0, 125.0), 13.0),  # metatarsal heads
                    ((-45.0, 0.0, 60.0), 25.0))  # midfoot
LEG_TOES = (((-62.0, 27.0, 180.0), 8.0), ((-63.0, 10.0, 182.0), 7.0), ((-63.0, -5.0, 176.0), 6.5),
            ((-63.0, -17.0, 168.0), 6.0), ((-63.0, -29.0, 158.0), 5.5))
LEG_MALLEOLI = (((5.0, 31.0, -2.0), 9.0), ((-8.0, -31.0, -6.0), 9.0))  # medial higher, lateral lower
LEG_KNEE_FLEXION_DEG = 35.0
LEG_THIGH_MM = 150.0


@dataclass(frozen=True)
class SyntheticLeg:
    """A lower-leg-with-foot skin mesh and its ground truth, in the mesh's (tilted) frame, mm.

    ``truth`` maps ``ankle`` (midpoint of the malleoli), ``heel`` (the heel's
    back, its most posterior point), ``toe_tip`` and, with a knee, ``knee``
    (where the shank's and the thigh's axes meet) to positions;
    ``leg_direction`` (unit, ankle -> knee) and ``foot_direction`` (unit,
    heel -> toes) are directions.
    """

    mesh: trimesh.Trimesh
    truth: dict[str, np.ndarray]


def example(seed: int = 0) -> trimesh.Trimesh:
    """The built-in example scan (``splintcad build --example``): :func:`forearm_with_hand`'s skin, mm.

    A forearm with a palm and a thumb, so the default build makes a wrist splint, the kind the tool
    is for (``forearm_with_hand(seed).truth`` holds its landmarks). Made once per seed and process
    (the construction's unions take about a second): each call returns a fresh copy."""
    return _example_mesh(seed).copy()


@functools.lru_cache(maxsize=4)
def _example_mesh(seed: int) -> trimesh.Trimesh:
    return forearm_with_hand(seed=seed).mesh


def lower_leg(knee: bool = False, seed: int = 0, step_mm: float = 3.0, shank_mm: float = LEG_SHANK_MM) -> SyntheticLeg:
    """A shank of ``shank_mm`` above the ankle on a foot at a right angle, with a knee and thigh if ``knee``.

    Built like :func:`forearm_with_hand`: the union (manifold3d) of the shank
    tube of :func:`forearm`, the foot (hull of heel, instep, midfoot and
    metatarsal balls), five toe balls, two malleoli and, with ``knee``, a thigh
    tube flexed at the knee; refined to ``step_mm`` edges and tilted by ``TILT``.
    """
    import manifold3d as mf

    def manifold(mesh):
        return mf.Manifold(mf.Mesh(vert_properties=np.asarray(mesh.vertices, np.float32),
                                   tri_verts=np.asarray(mesh.faces, np.uint32)))

    def ball(centre, radius):
        return mf.Manifold.sphere(radius, 48).translate(tuple(float(c) for c in centre))

    shank = forearm(length_mm=shank_mm, wrist_mm=LEG_ANKLE_MM, proximal_mm=LEG_CALF_MM, step_mm=step_mm,
                    seed=seed, tilt=False)
    # forearm() bends and flattens about (y, z) as a forearm's; as a shank its depth is z (forwards).
    parts = [manifold(shank)]
    parts.append(mf.Manifold.batch_hull([ball(c, r) for c, r in LEG_FOOT_SPHERES]).refine_to_length(step_mm))
    parts += [ball(c, r).refine_to_length(step_mm) for c, r in LEG_TOES + LEG_MALLEOLI]
    knee_point = None
    if knee:
        thigh = forearm(length_mm=LEG_THIGH_MM + 60.0, wrist_mm=(100.0, 100.0), proximal_mm=(140.0, 140.0),
                        step_mm=step_mm, seed=seed + 1, tilt=False)
        # Flexed: the thigh leans forwards (+z) from the knee by the flexion angle.
        knee_point = np.array([shank_mm - 40.0, 0.0, 0.0])
        rot = trimesh.transformations.rotation_matrix(np.radians(-LEG_KNEE_FLEXION_DEG), [0, 1, 0])
        move = trimesh.transformations.translation_matrix(knee_point - [30.0, 0.0, 0.0] @ rot[:3, :3].T)
        thigh.apply_transform(trimesh.transformations.concatenate_matrices(move, rot))
        parts.append(manifold(thigh))
    out = mf.Manifold.batch_boolean(parts, mf.OpType.Add).to_mesh()
    mesh = trimesh.Trimesh(np.asarray(out.vert_properties[:, :3], float), np.asarray(out.tri_verts), process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, "synthetic leg"
    (mc, _), (lc, _) = LEG_MALLEOLI
    heel_c, heel_r = LEG_FOOT_SPHERES[0]
    toe_c, toe_r = max(LEG_TOES, key=lambda b: b[0][2] + b[1])  # the toe reaching furthest forwards
    truth = {"ankle": 0.5 * (np.asarray(mc) + np.asarray(lc)),
             "heel": np.asarray(heel_c) - [0.0, 0.0, heel_r],
             "toe_tip": np.asarray(toe_c) + [0.0, 0.0, toe_r]}
    if knee_point is not None:
        truth["knee"] = knee_point
    rot = TILT[:3, :3]
    mesh.apply_transform(TILT)
    truth = {k: trimesh.transform_points(np.asarray(p, float)[None], TILT)[0] for k, p in truth.items()}
    truth["leg_direction"] = rot @ np.array([1.0, 0.0, 0.0])
    truth["foot_direction"] = rot @ np.array([0.0, 0.0, 1.0])
    return SyntheticLeg(mesh, truth)


def _cap_rings(ring: np.ndarray, phi: np.ndarray, depth_mm: float) -> np.ndarray:
    """Rings of a rounded cap over ``ring`` (n, 3): scaled by cos(phi) about its
    centre and moved ``depth_mm * sin(phi)`` along x."""
    centre = ring.mean(axis=0)
    scaled = centre + (ring - centre)[None] * np.cos(phi)[:, None, None]
    scaled[..., 0] = ring[None, :, 0] + depth_mm * np.sin(phi)[:, None]
    return scaled


def cylinder_lattice(nu: int = 5, nv: int = 4, spacing_mm: float = 13.0, radius_mm: float = 40.0) -> Lattice:
    """A small test lattice: a triangulated patch of a cylinder about the z axis.

    ``nv`` staggered rows of ``nu`` nodes, edges about ``spacing_mm`` long, on a
    cylinder of ``radius_mm``. Used by tests and benchmarks of the later stages.
    """
    u = np.arange(nu) * spacing_mm / radius_mm
    z = np.arange(nv) * spacing_mm * 0.866
    uu, zz = np.meshgrid(u, z)
    uu = uu + (np.arange(nv)[:, None] % 2) * 0.5 * spacing_mm / radius_mm
    v = np.stack([radius_mm * np.cos(uu), radius_mm * np.sin(uu), zz], -1).reshape(-1, 3)
    a = (np.arange(nv - 1)[:, None] * nu + np.arange(nu - 1)[None, :]).ravel()
    even = np.repeat(np.arange(nv - 1) % 2 == 0, nu - 1)
    b, c, d = a + 1, a + nu, a + nu + 1
    f1 = np.where(even[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    f2 = np.where(even[:, None], np.stack([b, d, c], 1), np.stack([a, d, c], 1))
    return Lattice(v, np.vstack([f1, f2]))
