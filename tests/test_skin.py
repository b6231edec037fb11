"""The clearance stage's skin distance and the cuts that keep a splint where a lattice fits.

Synthetic skins and axes only (fast): the sign of the distance beside a thin fin
of skin (a scan's fold), which the closest face's normal gets wrong; the open
rims' limits on the cuts when a rim runs along the middle of the limb; the
distal cut of a sleeve kept off a section thinner than two strut spacings.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from splintcad.mesh.axis import LimbAxis, Profile
from splintcad.mesh.trim import RIM_CLEARANCE_MM, rim_limits, thick_from
from splintcad.params import DesignParams
from splintcad.parts.skin import SkinDistance


def _box_with_fin() -> trimesh.Trimesh:
    """A 60 mm cube of skin with a zero-thickness fin (two faces back to back) standing 20 mm
    out of its top: a fold as photogrammetry leaves them."""
    box = trimesh.creation.box((60.0, 60.0, 60.0))
    fin_v = np.array([[-10.0, 0, 30], [10.0, 0, 30], [10.0, 0, 50], [-10.0, 0, 50]])
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    v = np.vstack([box.vertices, fin_v])
    f = np.vstack([box.faces, quad + 8, quad[:, ::-1] + 8])
    return trimesh.Trimesh(v, f, process=False)


def test_skin_distance_is_outside_beside_a_fin():
    """Beside the fin, 3 mm from it and 10 mm above the top, a point is outside by 3 mm on both
    sides (the fin's two faces cancel in the winding number); inside the cube stays inside."""
    sd = SkinDistance.of(_box_with_fin())
    d = sd.distance(np.array([[0.0, 3.0, 40.0], [0.0, -3.0, 40.0], [0.0, 0.0, 0.0], [0.0, 0.0, 55.0]]))
    np.testing.assert_allclose(d, [3.0, 3.0, -30.0, 5.0], atol=1e-6)
    _, direction = sd.query(np.array([[0.0, 3.0, 40.0], [0.0, -3.0, 40.0]]))
    np.testing.assert_allclose(direction, [[0, 1, 0], [0, -1, 0]], atol=1e-3)


def _axis(length: float) -> LimbAxis:
    return LimbAxis(origin=np.zeros(3), direction=np.array([0, 0, 1.0]), u=np.array([1.0, 0, 0]),
                    v=np.array([0, 1.0, 0]), t_distal=0.0, t_proximal=length)


def _ring(t_lo: float, t_hi: float) -> np.ndarray:
    """(n, 2, 3) rim segments spanning t_lo..t_hi along z (a rim's axial extent is all that counts)."""
    z = np.linspace(t_lo, t_hi, 8)
    pts = np.stack([30 * np.cos(z), 30 * np.sin(z), z], axis=1)
    return np.stack([pts[:-1], pts[1:]], axis=1)


def test_rim_limits_keep_to_the_longest_clear_stretch():
    """Cut ends only limit their own end; a window along the side (a cast's) takes the splint to the
    longer clear part beside it; no rim limits nothing."""
    params = DesignParams()
    m = params.offset_mm + RIM_CLEARANCE_MM
    axis = _axis(220.0)
    assert rim_limits((), axis, params) == (-np.inf, np.inf)
    assert rim_limits((_ring(215, 220),), axis, params) == (-np.inf, 215 - m)
    assert rim_limits((_ring(0, 3), _ring(215, 220)), axis, params) == (3 + m, 215 - m)
    # A window from 80 to 220 mm and a pin hole at its edge: the splint goes below the window.
    assert rim_limits((_ring(0, 3), _ring(80, 220), _ring(108, 123)), axis, params) == (3 + m, 80 - m)
    # A window near the distal end: above it.
    assert rim_limits((_ring(10, 90),), axis, params) == (90 + m, np.inf)


def test_a_sleeve_is_not_cut_through_thin_toes():
    """The distal cut goes where the section's narrow side is two spacings (26 mm at 13 mm)."""
    t = np.arange(0.0, 200.0, 5.0)
    width = np.minimum(4.0 + t, 80.0)  # a foot's toes widening into the forefoot
    prof = Profile(t=t, loops=np.ones(len(t), int), width_mm=width, depth_mm=np.full(len(t), 60.0),
                   perimeter_mm=np.pi * width, centre=np.zeros((len(t), 3)))
    axis = _axis(200.0)
    assert thick_from(axis, prof, DesignParams()) == pytest.approx(25.0)
    assert thick_from(axis, prof, DesignParams(spacing_mm=20.0)) == pytest.approx(40.0)


def _open_cup() -> trimesh.Trimesh:
    """A noisy ball of skin with its top cut off (an open rim, capped for the winding number)."""
    ball = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
    rng = np.random.default_rng(5)
    v = np.asarray(ball.vertices) * (1 + 0.004 * rng.standard_normal((len(ball.vertices), 1)))
    keep = v[ball.faces][:, :, 2].max(axis=1) < 18.0
    return trimesh.Trimesh(v, ball.faces[keep], process=True)


def test_distance_along_bars_is_the_pointwise_distance(monkeypatch):
    """Signs carried along a bar from point to point equal the winding number at every point, for
    bars in and out of an open scan (its cap), near the left-out faces of a cropped skin and across
    the skin; the winding number is evaluated at a fraction of the points."""
    cup = _open_cup()
    assert not cup.is_watertight
    rng = np.random.default_rng(2)
    a = rng.uniform(-40, 40, (400, 3))
    b = a + rng.normal(0.0, 12.0, (400, 3))
    t = np.linspace(0.0, 1.0, 9)
    pts = a[:, None] + t[None, :, None] * (b - a)[:, None]
    # The whole skin, and one cropped to the faces near x <= 5 (the rest left out of the distance).
    for near, share in ((None, 0.4), (np.array([[-30.0, -30.0, -30.0], [0.0, 30.0, 30.0]]), 0.9)):
        sd = SkinDistance.of(cup, near, margin_mm=5.0)
        expected = sd.distance(pts.reshape(-1, 3)).reshape(400, 9)
        assert (expected < 0).any() and (expected > 0).any()
        evaluated = []
        sign = sd._sign
        monkeypatch.setattr(sd, "_sign", lambda p: (evaluated.append(len(p)), sign(p))[1])
        np.testing.assert_array_equal(sd.distance_along(pts), expected)
        assert sum(evaluated) < share * pts.size / 3
        # Trial moves: ten bars from each of 40 ends, 1.5 mm off it, each row's sign from its end's.
        ends = a[:40]
        trials = ends[:, None] + rng.normal(0.0, 1.5, (40, 10, 3))
        rows = trials.reshape(-1, 1, 3) + t[None, :, None] * rng.normal(0.0, 10.0, (400, 1, 3))
        expected = sd.distance(rows.reshape(-1, 3)).reshape(400, 9)
        evaluated.clear()
        along = sd.distance_along(rows, before=ends, before_of=np.repeat(np.arange(40), 10))
        np.testing.assert_array_equal(along, expected)
        assert sum(evaluated) < share * rows.size / 3 and evaluated[0] <= 40  # the ends, once each
