"""The built-in example: a synthetic forearm-and-wrist skin mesh, generated, not read.

A closed tube about 200 mm long with elliptic cross-sections of about
55 x 40 mm at the wrist growing to about 75 x 60 mm proximally (muscle bulk),
a flattened ulnar side for mild asymmetry, a slight bend, smooth bumps and
scan-like noise of about 0.1 mm, and rounded end caps. Like a real scan it is
not aligned with the coordinate axes (the limb axis is tilted by ``TILT``).
Deterministic for a seed.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .lattice import Lattice

# The limb axis is rotated 20 degrees about z, then 15 degrees about y.
TILT = trimesh.transformations.concatenate_matrices(
    trimesh.transformations.rotation_matrix(np.radians(15), [0, 1, 0]),
    trimesh.transformations.rotation_matrix(np.radians(20), [0, 0, 1]))


def forearm(length_mm: float = 200.0, wrist_mm: tuple[float, float] = (55.0, 40.0),
            proximal_mm: tuple[float, float] = (75.0, 60.0), step_mm: float = 2.0,
            noise_mm: float = 0.1, seed: int = 0) -> trimesh.Trimesh:
    """A closed, outward-wound forearm skin mesh in mm, wrist (distal) end at the origin.

    Args:
        length_mm: wrist-to-elbow length of the tube (caps add a few mm).
        wrist_mm, proximal_mm: full width x depth of the cross-section ellipse
            at the wrist and at the proximal end.
        step_mm: approximate triangle edge length.
        noise_mm: standard deviation of the per-vertex scanner noise.
        seed: seed of the bumps and noise.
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
    # Tilted as a scanner would leave it; axis-aligned input also runs MeshLab's
    # distance-field resampling 4x slower (measured: 14 s against 3.6 s).
    mesh.apply_transform(TILT)
    return mesh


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
