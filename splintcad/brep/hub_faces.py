"""Boolean-free node hubs: a hub's faces built from closed-form intersection curves.

A node hub (see :mod:`splintcad.brep.hubs`) is a sphere of radius R at the node
centre c and m bar pieces of radii r_k < R, each a cylinder whose axis runs
through c. For that case every curve of the fused surface is known exactly (or,
between bars of different radii, as the root of a quadratic), so the faces can
be built directly instead of asking a boolean to find them (an OCCT fuse spends
most of its time intersecting and classifying what is known here).

The geometry. Let a_k be bar k's outward unit direction and measure a point of
its cylinder by its angle u (about the bar's axis, from its seam direction) and
its outward distance w from c. With h = sqrt(R^2 - r^2):

* the point is inside the sphere exactly when w < h: the sphere meets the
  cylinder in the circle w = h;
* it is inside bar j (angle theta between a_k and a_j) exactly when
  w < r cot(theta/2) cos(u - u_j), u_j being the angle of a_j seen from bar k:
  two equal cylinders through one point meet in their bisector plane, in an
  ellipse (centre c, semi-axes r and sqrt(r^2 + c_j^2), c_j = r cot(theta/2)).

So bar k's face is the annulus between its cut (a circle, or an ellipse where
the cut plane is tilted) and the *envelope*
E(u) = max(h, max_j c_j cos(u - u_j)), a chain of circle arcs (shared with the
sphere) and ellipse arcs (shared with bar j); its breakpoints are the roots of
h = c_j cos(u - u_j) and c_j cos(u - u_j) = c_l cos(u - u_l), in closed form.
The sphere's faces are what the circle arcs leave: the sphere minus the caps
x . a_k > h around the bars, bounded by loops of those same arcs.

Bars of different radii (a rim band's thicker bars) change three things: each
bar has its own h_k = sqrt(R^2 - r_k^2); bar j's bump on bar k is the upper root
w of a quadratic (``_Hub._bump``), not planar, so bar j and bar k meet in a
quartic curve, made a B-spline 3D curve through exact points (parameter: the
thinner bar's angle, on which it has no vertical tangent) with fitted pcurves on
both; and the breakpoints are found the other way round: a bump meets the
sphere's circle where the sphere meets both cap planes x . a_k = h_k and
x . a_j = h_j (closed form), two bumps cross where sampled differences change
sign, refined by bisection (``_Hub._breaks_mixed``). A thinner bar meets a
thicker bar's cylinder in a closed patch; where that patch's lower edge lies
outside the sphere the thicker bar's face would have a hole: refused.

Every edge is made once and shared by its two faces, with a parameter curve
(pcurve) on each: exact lines for the circles on their own cylinder and the
seams; elsewhere B-splines fitted to ``FIT_ERROR_MM`` (checked between the
samples): Bezier spans of degree 8, one where that is close enough (most
pcurves), else halved where they miss, up to ``MAX_SPAN_SPLITS`` times; OCCT's
approximation only where that fails.
Bar j's ellipse pcurve is bar k's under an exact affine map. Edge and vertex
tolerance is ``TOLERANCE_MM``.

The sphere's frame. Where it can, the sphere's poles and its seam half-circle
lie inside the bars' caps, so no sphere face touches them and each face is a
plain region of the sphere's parameter plane (outer loop counter-clockwise,
holes clockwise). Where it cannot (bars on one side only, as at a lattice
corner), one pole sits amid the bars and the seam's stretches through a face
become edges (a meridian arc used twice) and a pole inside a face a degenerate
edge, as OCCT's own spheres have. The rare configuration this module cannot
build (a pcurve that will not fit, an arc shared inconsistently, a thin bar's
patch leaving the sphere) raises :class:`NotDirect`; the caller fuses those
hubs with a boolean instead.

What each face adds to the volume of a solid it bounds ((1/3) of the flux of
x through it, as BRepGProp integrates a face) is known in closed form too: a
bar's face is a 1D integral over u between its envelope and its cut
(:meth:`_Hub.bar_volumes`), a sphere face's area and vector area line integrals
over its boundary in the sphere's (u, v) plane (Green's theorem,
:meth:`_Hub._use_fluxes`); ``hubs.run_direct`` reports them for the split.

The caller (``hubs.fuse_hubs``) checks the whole solid (BRepCheck, solid count,
volume against the mesh union), so a mistake here cannot pass silently.
"""

from __future__ import annotations

from math import comb, sqrt

import numpy as np
from OCP.BRep import BRep_Builder
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge
from OCP.Geom import (
    Geom_BSplineCurve,
    Geom_Circle,
    Geom_CylindricalSurface,
    Geom_Ellipse,
    Geom_Line,
    Geom_SphericalSurface,
)
from OCP.Geom2d import Geom2d_BSplineCurve, Geom2d_Line
from OCP.Geom2dAPI import Geom2dAPI_PointsToBSpline
from OCP.GeomAbs import GeomAbs_C2
from OCP.gp import gp_Ax2, gp_Ax3, gp_Circ, gp_Dir, gp_Dir2d, gp_Elips, gp_Lin, gp_Pnt, gp_Pnt2d
from OCP.TColgp import TColgp_Array1OfPnt, TColgp_Array1OfPnt2d
from OCP.TColStd import TColStd_Array1OfInteger, TColStd_Array1OfReal
from OCP.TopAbs import TopAbs_FORWARD, TopAbs_REVERSED
from OCP.TopLoc import TopLoc_Location
from OCP.TopoDS import TopoDS_Edge, TopoDS_Face, TopoDS_Vertex, TopoDS_Wire

TOLERANCE_MM = 1e-6
"""Tolerance given to the hub's vertices and edges (the pcurves are good to FIT_ERROR_MM)."""

FIT_ERROR_MM = 2e-7
"""What a pcurve may be off by (mm on the surface, checked between samples), well below TOLERANCE_MM."""

POLE_MARGIN = 0.05
"""How deep inside the caps (in cos of the angle) the sphere's poles and seam must lie."""

_TWO_PI = 2.0 * np.pi
_H = -1  # envelope piece on the sphere's circle (an index >= 0 is another bar: an ellipse)


class NotDirect(ValueError):
    """This hub's faces cannot be built directly; fuse it with a boolean instead."""


def _max_last(x: np.ndarray) -> np.ndarray:
    """``x.max(axis=-1)`` (the same numbers) as elementwise maxima of its last axis' slices: numpy
    reduces a short last axis (a hub's few bars) several times slower."""
    out = x[..., 0].copy()
    for j in range(1, x.shape[-1]):
        np.maximum(out, x[..., j], out=out)
    return out


def _cross(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs 10x more on one pair)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _pnt(x: np.ndarray) -> gp_Pnt:
    return gp_Pnt(float(x[0]), float(x[1]), float(x[2]))


def _dir(x: np.ndarray) -> gp_Dir:
    return gp_Dir(float(x[0]), float(x[1]), float(x[2]))


# --------------------------------------------------------------------------
# the envelope on every bar (numpy, no OCCT)
# --------------------------------------------------------------------------
def bumps(a: np.ndarray, x: np.ndarray, y: np.ndarray, r: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(m, m) heights c[k, j] = r_k cot(theta_kj / 2) and angles u[k, j] of bar j's ellipse on bar k
    (``r`` one radius or each bar's; c is the ellipse's height only where r_j = r_k)."""
    cos = np.clip(a @ a.T, -1.0, 1.0)
    np.fill_diagonal(cos, -1.0)  # a bar has no bump on itself
    if (cos > 1.0 - 1e-9).any():
        raise NotDirect("two bars at the node are parallel")
    c = np.asarray(r, float)[..., None] * np.sqrt((1.0 + cos) / (1.0 - cos))
    u = np.arctan2(y @ a.T, x @ a.T)
    return c, u


def envelope_value(u: np.ndarray, h: float, c: np.ndarray, uj: np.ndarray) -> np.ndarray:
    """(len(u), m + 1) the candidate heights at angles u: column 0 the sphere's h, then every bar's bump."""
    out = np.empty((len(u), len(c) + 1))
    out[:, 0] = h
    np.multiply(c[None, :], np.cos(u[:, None] - uj[None, :]), out=out[:, 1:])
    return out


def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(m, 1)``, kept per m (it costs more than the rest of :func:`_pieces`)."""
    if m not in _PAIRS:
        _PAIRS[m] = np.triu_indices(m, 1)
    return _PAIRS[m]


_PAIRS: dict = {}


def _pieces(h: float, c: np.ndarray, uj: np.ndarray, extra: np.ndarray) -> list[tuple[float, float, int]]:
    """Envelope of one bar as pieces (u0, u1, which) covering [0, 2 pi]; which is _H or the other bar.

    Breakpoints: where a bump crosses h, where two bumps cross, 0 (the seam)
    and the ``extra`` angles (other bars' seam points on this bar's ellipses).
    """
    m = len(c)
    cand = [np.zeros(1), np.asarray(extra, float)]
    up = c > h
    if up.any():
        half = np.arccos(h / c[up])
        cand += [uj[up] - half, uj[up] + half]
    j, l = _pairs(m)
    keep = up[j] | up[l]
    j, l = j[keep], l[keep]
    aa = c[j] * np.cos(uj[j]) - c[l] * np.cos(uj[l])
    bb = c[j] * np.sin(uj[j]) - c[l] * np.sin(uj[l])
    root = np.arctan2(-aa, bb)
    cand += [root, root + np.pi]
    return _merged_pieces(np.concatenate(cand), extra, lambda mid: envelope_value(mid, h, c, uj))


def _merged_pieces(cand: np.ndarray, extra: np.ndarray, value) -> list[tuple[float, float, int]]:
    """The envelope's pieces (u0, u1, which) between the candidate breakpoints ``cand`` (radians),
    each piece what is highest at its middle (``value(u)``: (len(u), m + 1) heights, column 0 the
    sphere's), neighbours on the same surface merged except at 0 and the ``extra`` angles."""
    u = np.unique(np.mod(cand, _TWO_PI))
    u = np.append(u, _TWO_PI)
    u = u[np.concatenate([[True], np.diff(u) > 1e-12])]
    u[-1] = _TWO_PI
    mid = 0.5 * (u[:-1] + u[1:])
    which = np.argmax(value(mid), axis=1) - 1  # -1 is the sphere (_H)
    must = np.zeros(len(u) - 1, bool)  # breaks that stay even between equal pieces
    must[0] = True
    for x in np.mod(np.asarray(extra, float), _TWO_PI):
        must[int(np.argmin(np.abs(u[:-1] - x)))] = True
    pieces: list[tuple[float, float, int]] = []
    for i in range(len(mid)):
        if pieces and pieces[-1][2] == which[i] and not must[i]:
            pieces[-1] = (pieces[-1][0], float(u[i + 1]), pieces[-1][2])
        else:
            pieces.append((float(u[i]), float(u[i + 1]), int(which[i])))
    return pieces


# --------------------------------------------------------------------------
# curves: numpy evaluators and OCCT edges
# --------------------------------------------------------------------------
class _Curve:
    """A circle or ellipse c + cos t p + sin t q (t in radians), with its OCCT curve."""

    def __init__(self, centre: np.ndarray, p: np.ndarray, q: np.ndarray):
        self.centre, self.p, self.q = centre, p, q
        lp, lq = sqrt(float(p.dot(p))), sqrt(float(q.dot(q)))  # as np.linalg.norm, without its overhead
        ax = gp_Ax2(_pnt(centre), _dir(_cross(p, q)), _dir(p))
        self.geom = Geom_Circle(gp_Circ(ax, lp)) if abs(lp - lq) < 1e-12 else Geom_Ellipse(gp_Elips(ax, lp, lq))

    def __call__(self, t: np.ndarray) -> np.ndarray:
        return self.centre + np.cos(t)[:, None] * self.p + np.sin(t)[:, None] * self.q


def _approximate(uv: np.ndarray, t: np.ndarray):
    """A 2D B-spline approximating (u, v) samples at curve parameters t.

    Degree up to 8, so few poles: BRepCheck's curve-on-surface test costs about
    as much per knot span, and a cubic interpolant's many spans made checking
    the solid 7x slower."""
    pts = TColgp_Array1OfPnt2d(1, len(t))
    par = TColStd_Array1OfReal(1, len(t))
    for i, ((u, v), ti) in enumerate(zip(uv.tolist(), t.tolist()), start=1):
        pts.SetValue(i, gp_Pnt2d(u, v))
        par.SetValue(i, ti)
    fit = Geom2dAPI_PointsToBSpline(pts, par, 5, 8, GeomAbs_C2, 0.1 * FIT_ERROR_MM)
    if not fit.IsDone():
        raise NotDirect("pcurve approximation failed")
    curve = fit.Curve()
    # The fit comes back on [0, 1]; the edge needs the curve's own parameter t.
    knots = TColStd_Array1OfReal(1, curve.NbKnots())
    curve.Knots(knots)
    for i in range(1, curve.NbKnots() + 1):
        knots.SetValue(i, t[0] + curve.Knot(i) * (t[-1] - t[0]))
    curve.SetKnots(knots)
    return curve


def _bernstein(s: np.ndarray, degree: int) -> np.ndarray:
    """(len(s), degree + 1) Bernstein basis at s in [0, 1]."""
    i = np.arange(degree + 1)
    return np.array([comb(degree, k) for k in i]) * s[:, None] ** i * (1.0 - s[:, None]) ** (degree - i)


BEZIER_DEGREE = 8
_BEZ_ALL = _bernstein(np.linspace(0.0, 1.0, 33), BEZIER_DEGREE)  # the 17 samples (even rows) and midpoints
# Least squares for the inner poles with the end poles on the end samples (a Bezier passes through those).
_BEZ_INNER = np.linalg.pinv(_BEZ_ALL[::2, 1:-1])


def _bezier_poles(uv_all: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The poles (..., 9, 2) of Bezier spans of degree 8 fitted to 17 (u, v) samples each (the even
    rows of ``uv_all`` (..., 33, 2), uniform in the curve's parameter) and their errors (u, v
    units) at all 33 rows, the samples and the points halfway; numpy least squares with one
    fixed matrix."""
    uv = uv_all[..., ::2, :]
    ends = uv[..., [0, -1], :]
    inner = _BEZ_INNER @ (uv - _BEZ_ALL[::2, [0, -1]] @ ends)
    poles = np.concatenate([ends[..., :1, :], inner, ends[..., 1:, :]], axis=-2)
    return poles, np.abs(_BEZ_ALL @ poles - uv_all)


def _spline(spans: list[tuple[np.ndarray, float, float]]):
    """A 2D B-spline of degree 8 made of Bezier spans (poles, t0, t1) that follow one another, each
    ending on the next one's first pole: knots of multiplicity 8 between them (C0 there)."""
    poles, knots, mults = _joined_spans(spans)
    arr = TColgp_Array1OfPnt2d(1, len(poles))
    for i, (u, v) in enumerate(poles.tolist(), start=1):
        arr.SetValue(i, gp_Pnt2d(u, v))
    return Geom2d_BSplineCurve(arr, knots, mults, BEZIER_DEGREE)


def _joined_spans(spans: list[tuple[np.ndarray, float, float]]):
    """The poles (shared end poles once), knots and multiplicities of Bezier spans joined C0."""
    poles = spans[0][0] if len(spans) == 1 else np.vstack([spans[0][0]] + [p[1:] for p, _, _ in spans[1:]])
    n = len(spans) + 1
    knots, mults = TColStd_Array1OfReal(1, n), TColStd_Array1OfInteger(1, n)
    for i, t in enumerate([spans[0][1]] + [t1 for _, _, t1 in spans], start=1):
        knots.SetValue(i, t)
        mults.SetValue(i, BEZIER_DEGREE + 1 if i in (1, n) else BEZIER_DEGREE)
    return poles, knots, mults


MAX_SPAN_SPLITS = 8
"""How often :func:`_fit` may halve a Bezier span that misses. Only spans that miss are halved, so
a sphere arc passing close to a pole gets many short spans there and few elsewhere; 5 halvings
left some arcs of tight jittered lattices 2.4e-7 mm off, 8 fit them."""


def _mapped(pc, su: float, ou: float, sv: float, ov: float = 0.0):
    """The 2D B-spline ``pc`` under (u, v) -> (su u + ou, sv v + ov), same parameter."""
    n = pc.NbPoles()
    poles = TColgp_Array1OfPnt2d(1, n)
    for i in range(1, n + 1):
        p = pc.Pole(i)
        poles.SetValue(i, gp_Pnt2d(su * p.X() + ou, sv * p.Y() + ov))
    knots, mults = TColStd_Array1OfReal(1, pc.NbKnots()), TColStd_Array1OfInteger(1, pc.NbKnots())
    pc.Knots(knots)
    pc.Multiplicities(mults)
    return Geom2d_BSplineCurve(poles, knots, mults, pc.Degree())


class _Surface:
    """A cylinder or sphere about centre c with frame (x, y, z): its OCCT surface and (u, v) of points."""

    def __init__(self, centre: np.ndarray, x: np.ndarray, z: np.ndarray, radius: float, sphere: bool):
        self.centre, self.x, self.z, self.y = centre, x, z, _cross(z, x)
        self.radius, self.sphere = radius, sphere
        ax = gp_Ax3(_pnt(centre), _dir(z), _dir(x))
        self.geom = Geom_SphericalSurface(ax, radius) if sphere else Geom_CylindricalSurface(ax, radius)

    def uv(self, pts: np.ndarray, u_lo: float) -> np.ndarray:
        """(n, 2) parameters of points on the surface, u continuous and starting in [u_lo, u_lo + 2 pi)."""
        return _surface_uv(pts - self.centre, self.x, self.y, self.z, self.radius, self.sphere, u_lo)


def _surface_uv(q: np.ndarray, x, y, z, radius, sphere, u_lo) -> np.ndarray:
    """(..., n, 2) parameters of runs of n points q (..., n, 3), taken from their surfaces' centres,
    on cylinders or spheres with frames x, y, z (..., 3) and radii (...): u continuous along each
    run and starting in [u_lo, u_lo + 2 pi) (u_lo (...)), or with its middle point's u in
    [0, 2 pi) where u_lo is None."""
    def dot(axis):  # q . axis along the last dimension, (..., n)
        return (q @ axis[..., None])[..., 0]

    u = np.arctan2(dot(y), dot(x))
    u[..., 1:] -= _TWO_PI * np.cumsum(np.round(np.diff(u, axis=-1) / _TWO_PI), axis=-1)  # unwrapped
    if u_lo is None:
        middle = u[..., u.shape[-1] // 2]
        u += (np.mod(middle, _TWO_PI) - middle)[..., None]
    else:
        u += (_TWO_PI * np.ceil((u_lo - u[..., 0]) / _TWO_PI))[..., None]
    w = dot(z)
    out = np.empty(u.shape + (2,))
    out[..., 0] = u
    if np.ndim(sphere) == 0 and not sphere:  # a cylinder's v is w itself
        out[..., 1] = w
        return out
    radius, sphere = np.asarray(radius, float)[..., None], np.asarray(sphere)[..., None]
    out[..., 1] = np.where(sphere, np.arcsin(np.clip(w / radius, -1.0, 1.0)), w)
    return out


class _HubBuilder:
    """Builds the shared vertices and edges and the faces of one hub."""

    def __init__(self):
        self.b = BRep_Builder()
        self.vertices: list[TopoDS_Vertex] = []
        self.xyz: list[np.ndarray] = []

    def vertex(self, x: np.ndarray) -> int:
        v = TopoDS_Vertex()
        self.b.MakeVertex(v, _pnt(x), TOLERANCE_MM)
        self.vertices.append(v)
        self.xyz.append(np.asarray(x, float))
        return len(self.vertices) - 1

    def edge(self, curve, t0: float, t1: float, v0: int, v1: int) -> TopoDS_Edge:
        mk = BRepBuilderAPI_MakeEdge(curve, self.vertices[v0], self.vertices[v1], t0, t1)
        if not mk.IsDone():
            raise NotDirect(f"edge construction failed (error {mk.Error()})")
        e = mk.Edge()
        self.b.UpdateEdge(e, TOLERANCE_MM)
        return e

    def pcurve(self, e: TopoDS_Edge, pc, surf: _Surface) -> None:
        self.b.UpdateEdge(e, pc, surf.geom, TopLoc_Location(), TOLERANCE_MM)

    def face(self, surf: _Surface, wires: list[list[tuple[TopoDS_Edge, bool]]]) -> TopoDS_Face:
        f = TopoDS_Face()
        self.b.MakeFace(f, surf.geom, TOLERANCE_MM)
        for loop in wires:
            w = TopoDS_Wire()
            self.b.MakeWire(w)
            for e, forward in loop:
                self.b.Add(w, e.Oriented(TopAbs_FORWARD if forward else TopAbs_REVERSED))
            w.Closed(True)
            self.b.Add(f, w)
        return f


def _fit(curve: _Curve, t0: float, t1: float, surf: _Surface, u_lo: float):
    """The pcurve of ``curve`` (t0..t1) on ``surf``, its u starting in [u_lo, u_lo + 2 pi), and its
    sampled (u, v) points.

    First as Bezier spans of degree 8 (:func:`_bezier_poles`, 17 samples each,
    checked on them and halfway between them): one span, and a span that misses
    ``FIT_ERROR_MM`` (measured on the surface) is halved, up to
    ``MAX_SPAN_SPLITS`` times. Spans go only where the curve needs them: a
    sphere arc passing near a pole sweeps u fast there. This fits all but a few
    pcurves (see :func:`_fit_occt`, the fallback) at a small fraction of the
    cost of OCCT's fit.
    """
    scale = np.array([surf.radius, surf.radius if surf.sphere else 1.0])  # mm per unit of u, v (at most)
    spans, samples = [], []

    def span(a: float, b: float, lo: float, splits: int) -> bool:
        uv_all = surf.uv(curve(np.linspace(a, b, 33)), lo)
        poles, err = _bezier_poles(uv_all)
        if float((err * scale).max()) <= FIT_ERROR_MM:
            spans.append((poles, a, b))
            samples.append(uv_all[::2] if not samples else uv_all[2::2])
            return True
        if splits == MAX_SPAN_SPLITS:
            return False
        m = 0.5 * (a + b)  # each half starts on a sample of this span: its u fixes the half's
        return span(a, m, uv_all[0, 0] - np.pi, splits + 1) and span(m, b, uv_all[16, 0] - np.pi, splits + 1)

    if span(t0, t1, u_lo, 0):
        return _spline(spans), np.vstack(samples)
    return _fit_occt(curve, t0, t1, surf, u_lo)


def _fit_occt(curve: _Curve, t0: float, t1: float, surf: _Surface, u_lo: float):
    """:func:`_fit` by OCCT's approximation (:func:`_approximate`), the samples doubling from 17 until
    the pcurve is within ``FIT_ERROR_MM`` of the curve halfway between them. After the first miss
    they are spaced by (u, v) arc length as much as by t."""
    scale = np.array([surf.radius, surf.radius if surf.sphere else 1.0])
    n, spacing, dense_t = 17, None, None
    while True:
        if spacing is None:
            t_all = np.linspace(t0, t1, 2 * n - 1)  # the samples and the points halfway, in one unwrapped run
        else:
            t_all = np.interp(np.linspace(0.0, 1.0, 2 * n - 1), spacing, dense_t)
        uv_all = surf.uv(curve(t_all), u_lo)
        t, uv = t_all[::2], uv_all[::2]
        pc = _approximate(uv, t)
        got = np.array([(p.X(), p.Y()) for p in map(pc.Value, t_all[1::2].tolist())])
        err = float((np.abs(got - uv_all[1::2]) * scale).max())
        if err <= FIT_ERROR_MM:
            return pc, uv
        if n >= 257:
            raise NotDirect(f"a pcurve stays {err:.1e} mm off its curve")
        if spacing is None:
            dense_t = np.linspace(t0, t1, 1025)
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(surf.uv(curve(dense_t), u_lo), axis=0),
                                                                axis=1))])
            spacing = 0.5 * (arc / arc[-1] + np.linspace(0.0, 1.0, len(dense_t)))
        n = 2 * n - 1


def _fit_all(curves: list[_Curve], t0: np.ndarray, t1: np.ndarray, surfs: list[_Surface],
             u_lo: np.ndarray | None, catch: bool = False) -> list:
    """:func:`_fit` of many curves (circles and ellipses), every level of span halving in one numpy
    pass over all the spans still missing (per span that took about 100 us of small-array overhead);
    a curve with a span that misses after ``MAX_SPAN_SPLITS`` halvings goes to :func:`_fit_occt`.
    ``u_lo`` None: each curve's u is taken where its middle lies in [0, 2 pi) (a sphere arc that
    does not cross the seam). Returns (pcurve, samples) per curve; with ``catch`` the
    :class:`NotDirect` of a curve that does not fit in its place instead of raising it. Every
    curve's numbers are its own (row by row), so curves fitted together or apart fit the same."""
    if not curves:
        return []
    m = len(curves)
    centre, p, q = (np.stack([getattr(c, a) for c in curves]) for a in ("centre", "p", "q"))
    x, y, z, origin = (np.stack([getattr(f, a) for f in surfs]) for a in ("x", "y", "z", "centre"))
    radius = np.array([f.radius for f in surfs])
    sphere = np.array([f.sphere for f in surfs])
    scale = np.stack([radius, np.where(sphere, radius, 1.0)], axis=1)  # mm per unit of u, v (at most)
    own, a, b, lo = np.arange(m), np.asarray(t0, float), np.asarray(t1, float), u_lo
    done: list[list] = [[] for _ in range(m)]
    failed, first_lo = np.zeros(m, bool), None
    for level in range(MAX_SPAN_SPLITS + 1):
        t = a[:, None] + (b - a)[:, None] * _SPAN_STEPS
        t[:, -1] = b
        pts = centre[own, None] + np.cos(t)[..., None] * p[own, None] + np.sin(t)[..., None] * q[own, None]
        uv_all = _surface_uv(pts - origin[own, None], x[own], y[own], z[own], radius[own], sphere[own], lo)
        if first_lo is None:
            first_lo = uv_all[:, 0, 0] - 1e-9
        poles, err_uv = _bezier_poles(uv_all)
        ok = (err_uv * scale[own, None]).max(axis=(1, 2)) <= FIT_ERROR_MM
        if level == 0:  # most curves: one span
            single = ok
        for i in np.nonzero(ok)[0].tolist():
            done[own[i]].append((a[i], b[i], poles[i], uv_all[i]))
        miss = ~ok & ~failed[own]
        if level == MAX_SPAN_SPLITS:
            failed[own[miss]] = True
        if not miss.any() or level == MAX_SPAN_SPLITS:
            break
        # Each half starts on a sample of its span: that sample's u fixes the half's.
        mid = 0.5 * (a + b)
        lo = np.concatenate([uv_all[miss, 0, 0], uv_all[miss, 16, 0]]) - np.pi
        own, a, b = np.tile(own[miss], 2), np.concatenate([a[miss], mid[miss]]), np.concatenate([mid[miss], b[miss]])
    out = []
    for i in range(m):
        if single[i]:
            _, _, poles_i, uv_i = done[i][0]
            out.append((_spline([(poles_i, t0[i], t1[i])]), uv_i[::2]))
            continue
        if failed[i]:
            try:
                out.append(_fit_occt(curves[i], t0[i], t1[i], surfs[i], first_lo[i]))
            except NotDirect as exc:
                if not catch:
                    raise
                out.append(exc)
            continue
        spans = sorted(done[i], key=lambda s: s[0])
        samples = np.vstack([spans[0][3][::2]] + [s[3][2::2] for s in spans[1:]])
        out.append((_spline([(s[2], s[0], s[1]) for s in spans]), samples))
    return out


_SPAN_STEPS = np.linspace(0.0, 1.0, 33)


def _fitted(fits: list) -> list:
    """``fits`` as :func:`_fit_all` gives them with ``catch``, raising the first curve's :class:`NotDirect`."""
    for fit in fits:
        if isinstance(fit, NotDirect):
            raise fit
    return fits


def _fit_requests(requests: list[tuple]) -> list[list]:
    """:func:`_fit_all` of several batches of curves (curves, t0, t1, surfaces, u_lo), the batches
    with u_lo alike (None or given) fitted together in one pass; per batch its fits, a curve that
    does not fit as its :class:`NotDirect`."""
    out: list[list] = [[] for _ in requests]
    for given in (True, False):
        mine = [i for i, r in enumerate(requests) if (r[4] is not None) == given and len(r[0])]
        if not mine:
            continue
        fits = _fit_all([c for i in mine for c in requests[i][0]],
                        np.concatenate([requests[i][1] for i in mine]), np.concatenate([requests[i][2] for i in mine]),
                        [f for i in mine for f in requests[i][3]],
                        np.concatenate([requests[i][4] for i in mine]) if given else None, catch=True)
        at = 0
        for i in mine:
            out[i] = fits[at:at + len(requests[i][0])]
            at += len(requests[i][0])
    return out


class _Sampled:
    """A curve known by its points (``points(t)``: (len(t), 3) mm) and an OCCT curve fitted to them."""

    def __init__(self, points, geom):
        self.points, self.geom = points, geom

    def __call__(self, t: np.ndarray) -> np.ndarray:
        return self.points(t)


def _fit_3d(points, t0: float, t1: float) -> Geom_BSplineCurve:
    """A 3D B-spline of degree 8 within ``FIT_ERROR_MM`` of ``points(t)`` (t0..t1, checked on and
    between its samples), parameter t: Bezier spans, a span that misses halved up to
    ``MAX_SPAN_SPLITS`` times (as :func:`_fit` does for pcurves)."""
    spans = []

    def span(a: float, b: float, splits: int) -> bool:
        poles, err = _bezier_poles(points(np.linspace(a, b, 33)))
        if float(err.max()) <= FIT_ERROR_MM:
            spans.append((poles, a, b))
            return True
        if splits == MAX_SPAN_SPLITS:
            return False
        m = 0.5 * (a + b)
        return span(a, m, splits + 1) and span(m, b, splits + 1)

    if not span(t0, t1, 0):
        raise NotDirect("a bar-bar curve does not fit")
    poles, knots, mults = _joined_spans(spans)
    arr = TColgp_Array1OfPnt(1, len(poles))
    for i, (x, y, z) in enumerate(poles.tolist(), start=1):
        arr.SetValue(i, gp_Pnt(x, y, z))
    return Geom_BSplineCurve(arr, knots, mults, BEZIER_DEGREE)


def _sphere_frame(a: np.ndarray, cos_alpha: float | np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], bool]:
    """Pole and seam directions of the node's sphere, and whether the seam lies inside the caps.

    Candidate poles: the bars' directions, the mid-directions of pairs of bars
    and their mean. Best: both poles and the whole seam half-circle inside the
    caps by ``POLE_MARGIN`` (the seam at one of 36 azimuths), so no face touches
    them; of those frames, the one whose poles lie farthest (in angle) from every
    cap circle, since a pcurve near a pole turns fast. Where no frame has the seam
    inside (bars on one side only, as at a lattice corner), the north pole must
    still be in a cap, and the poles as far from the circles as can be.

    The seams are sampled for the four candidates farthest from the circles
    first, and for the rest only if none of those has its seam inside: the
    choice is the same as sampling all of them at once.
    """
    i, j = _pairs(len(a))
    poles = np.vstack([a, a[i] + a[j], a.sum(axis=0)[None, :]])
    norm = np.linalg.norm(poles, axis=1)
    poles = poles[norm > 1e-6] / norm[norm > 1e-6, None]
    poles = poles[(poles @ a.T - cos_alpha).max(axis=1) > 0]  # the north pole must be inside a cap (a bar's own is)
    # Angular distance of either pole from the nearest cap circle; candidates farthest first.
    za = poles @ a.T
    gap = np.abs(np.arccos(np.clip(np.stack([za, -za]), -1.0, 1.0)) - np.arccos(cos_alpha)).min(axis=(0, 2))
    poles = poles[np.argsort(-gap, kind="stable")]
    for lo, hi in ((0, 4), (4, len(poles))):
        if lo >= len(poles):
            break
        rim, k, clear = _seams(poles[lo:hi], a, cos_alpha)
        if clear.any():
            best = int(np.argmax(clear))
            return (poles[lo + best], rim[best, k[best]]), True
        if lo == 0:
            first = rim[0, k[0]]
    return (poles[0], first), False


_SEAM_THETA = np.linspace(0.0, np.pi, 37)
_SEAM_PHI = np.linspace(0.0, _TWO_PI, 36, endpoint=False)


def _seams(poles: np.ndarray, a: np.ndarray, cos_alpha: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each pole: its 36 seam directions (p, 36, 3), the one whose half-circle lies deepest in
    the caps, and whether that one is inside them by ``POLE_MARGIN``."""
    theta, phi = _SEAM_THETA, _SEAM_PHI
    ref = np.where(np.abs(poles[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(poles, ref)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(poles, e1)
    rim = np.cos(phi)[None, :, None] * e1[:, None, :] + np.sin(phi)[None, :, None] * e2[:, None, :]  # (p, 36, 3)
    pts = (np.cos(theta)[None, None, :, None] * poles[:, None, None, :]
           + np.sin(theta)[None, None, :, None] * rim[:, :, None, :])  # (p, 36, 37, 3) seam half-circles
    depth = _max_last(pts @ a.T - cos_alpha).min(axis=2)  # (p, 36) worst point of each seam
    k = np.argmax(depth, axis=1)
    return rim, k, depth[np.arange(len(poles)), k] >= POLE_MARGIN


def _seam_edges(hb: _HubBuilder, sph: _Surface, crossings: list[int], south_in_face: bool) -> list:
    """Edge uses for the stretches of the sphere's seam that lie in a face, and its south pole.

    Walking the seam half-circle from the north pole (inside a cap) to the south
    pole, every crossing of a cap circle enters or leaves a face; each stretch
    inside is one edge (a meridian arc) used twice, up along u = 2 pi and down
    along u = 0, and a south pole inside a face adds a degenerate edge along
    v = -pi/2.
    """
    pts = np.array([hb.xyz[v] for v in crossings]).reshape(-1, 3)
    lat = sph.uv(pts, 0.0)[:, 1] if len(pts) else np.zeros(0)
    order = np.argsort(-lat)
    stops = [(crossings[i], float(lat[i])) for i in order]
    if len(stops) % 2 != int(south_in_face):
        raise NotDirect("the sphere's seam enters and leaves the faces inconsistently")
    if south_in_face:
        pole = hb.vertex(sph.centre - sph.radius * sph.z)
        stops.append((pole, -np.pi / 2))
    # The seam half-circle with parameter t = v + pi/2 (in [0, pi], as OCCT keeps a circle's range).
    meridian = Geom_Circle(gp_Circ(gp_Ax2(_pnt(sph.centre), _dir(-sph.y), _dir(-sph.z)), sph.radius))
    up = Geom2d_Line(gp_Pnt2d(_TWO_PI, -np.pi / 2), gp_Dir2d(0.0, 1.0))
    down = Geom2d_Line(gp_Pnt2d(0.0, -np.pi / 2), gp_Dir2d(0.0, 1.0))
    uses = []
    for (top, v_top), (bot, v_bot) in zip(stops[::2], stops[1::2]):
        e = hb.edge(meridian, v_bot + np.pi / 2, v_top + np.pi / 2, bot, top)
        hb.b.UpdateEdge(e, up, down, sph.geom, TopLoc_Location(), TOLERANCE_MM)
        uses.append((e, True, np.array([[_TWO_PI, v_bot], [_TWO_PI, v_top]])))
        uses.append((e, False, np.array([[0.0, v_top], [0.0, v_bot]])))
    if south_in_face:
        e = TopoDS_Edge()
        hb.b.MakeEdge(e)
        hb.b.UpdateEdge(e, Geom2d_Line(gp_Pnt2d(0.0, -np.pi / 2), gp_Dir2d(1.0, 0.0)), sph.geom,
                        TopLoc_Location(), TOLERANCE_MM)
        hb.b.Add(e, hb.vertices[pole].Oriented(TopAbs_FORWARD))
        hb.b.Add(e, hb.vertices[pole].Oriented(TopAbs_REVERSED))
        hb.b.Range(e, 0.0, _TWO_PI)
        hb.b.Degenerated(e, True)
        uses.append((e, True, np.array([[0.0, -np.pi / 2], [_TWO_PI, -np.pi / 2]])))
    return uses


def _chain(uses: list) -> list:
    """Loops (edge uses, (u, v) polygon, indices of the uses) from edge uses joined end to start in the
    (u, v) plane."""
    starts = np.array([uv[0] for _, _, uv in uses])
    used = np.zeros(len(uses), bool)
    loops = []
    for i0 in range(len(uses)):
        if used[i0]:
            continue
        loop, poly, idx, i = [], [], [], i0
        while not used[i]:
            used[i] = True
            e, forward, uv = uses[i]
            loop.append((e, forward))
            idx.append(i)
            poly.append(uv)
            gap = np.abs(starts - uv[-1]).max(axis=1)
            gap[used & (np.arange(len(uses)) != i0)] = np.inf
            i = int(np.argmin(gap))
            if gap[i] > 1e-6:
                raise NotDirect("a sphere loop does not close")
        if i != i0:
            raise NotDirect("sphere loops do not close")
        loops.append((loop, np.vstack(poly), idx))
    return loops


def _polygon_area(uv: np.ndarray) -> float:
    return 0.5 * float(np.sum(uv[:, 0] * np.roll(uv[:, 1], -1) - np.roll(uv[:, 0], -1) * uv[:, 1]))


def _inside(pt: np.ndarray, poly: np.ndarray) -> bool:
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = (y > pt[1]) != (yn > pt[1])
    xint = x + (pt[1] - y) * (xn - x) / np.where(yn == y, 1.0, yn - y)
    return bool(np.count_nonzero(cross & (pt[0] < xint)) % 2)


def hub_faces(centre: np.ndarray, node_radius: float, bar_radius: float, d: np.ndarray, seam: np.ndarray,
              sign: np.ndarray, v_cut: np.ndarray,
              origin: np.ndarray | None = None,
              tilt: np.ndarray | None = None, volumes: bool = False):
    """The faces of one node hub, built directly; raises :class:`NotDirect` where that is not possible.

    Args:
        centre: (3,) node centre, mm.
        node_radius: sphere radius R, mm; bar_radius: the bars' radius r < R, or (m,) each bar's, mm.
        d, seam: (m, 3) each bar's axis direction and seam direction (the bar's
            frame, shared with the hub at its other end).
        sign: (m,) +1 where the bar points away from this node, -1 where towards.
        v_cut: (m,) the cut's position along each bar's axis from ``centre`` (mm,
            so sign * v_cut > 0).
        origin: (m, 3) where each bar's cylinder surface is located, a point of
            its axis (default ``centre``). Locating a bar that runs whole to
            another node at that node makes OCCT's later fuse with the other
            node's sphere and bars find exact circles and ellipses (see
            :mod:`splintcad.brep.hubs`).
        tilt: (m, 2) each cut's tilt (s, t): the cut plane passes through the
            axis at ``v_cut`` and meets the cylinder at v_cut + s cos u + t sin u
            (u the angle from the seam), an ellipse; default zero, a circle.

    Returns the faces (m cylinder faces and the sphere's faces, with shared
    edges) and the m cut edges, which are the hub's only free edges; with
    ``volumes`` also what each face adds to the volume of a solid it bounds
    (mm^3, as BRepGProp integrates a face about the origin, in closed form:
    :meth:`_Hub.bar_volumes`, :meth:`_Hub._use_fluxes`).
    """
    out = many_hub_faces([(centre, node_radius, bar_radius, d, seam, sign, v_cut, origin, tilt)], volumes)[0]
    if isinstance(out, NotDirect):
        raise out
    return out


def many_hub_faces(hubs: list[tuple], volumes: bool = False) -> list:
    """:func:`hub_faces` of many hubs, each given as the tuple of its arguments (``centre`` to
    ``tilt``): per hub what :func:`hub_faces` returns, or the :class:`NotDirect` that refused it.

    The hubs are built side by side, their pcurve fits in common numpy passes
    (:func:`_fit_requests`: every hub's ellipse arcs, then every hub's sphere
    arcs) instead of two per hub, which is most of what a fit costs; each hub's
    numbers are those it has built alone."""
    out: list = [None] * len(hubs)
    pending = []
    for i, (centre, node_radius, bar_radius, d, seam, sign, v_cut, origin, tilt) in enumerate(hubs):
        centre = np.asarray(centre, float)
        origin = np.broadcast_to(centre, d.shape) if origin is None else np.asarray(origin, float)
        tilt = np.zeros((len(d), 2)) if tilt is None else np.asarray(tilt, float)
        try:
            steps = _Hub(centre, float(node_radius), bar_radius, d, seam, sign, v_cut, origin, tilt).build(volumes)
            pending.append((i, steps, next(steps)))
        except NotDirect as exc:
            out[i] = exc
    while pending:
        fits = _fit_requests([request for _, _, request in pending])
        still = []
        for (i, steps, _), fit in zip(pending, fits):
            try:
                still.append((i, steps, steps.send(fit)))
            except StopIteration as done:
                out[i] = done.value
            except NotDirect as exc:
                out[i] = exc
        pending = still
    return out


_GAUSS = np.polynomial.legendre.leggauss(16)
"""Gauss-Legendre nodes and weights on [-1, 1] for :func:`_integrate`."""


def _integrate(f, a: np.ndarray, b: np.ndarray, tol: float | np.ndarray) -> np.ndarray:
    """(p, k) int_a^b f(u, i) du over each of the p intervals (a, b), f vectorised ((n,) or (n, k)
    values at angles u of intervals i), by Gauss-Legendre, an interval halved where its two halves
    differ from the whole by more than ``tol`` (one, or each interval's; halved with every halving;
    a piece of a thinner bar's bump on a thicker bar can end near the square-root corner of its
    patch, a sphere arc near a pole turns fast). Each interval's result depends on it alone, so
    integrating intervals together or apart gives the same numbers."""
    x, w = _GAUSS
    n, s = len(x), 0.5 * (x + 1.0)
    a, b = np.asarray(a, float), np.asarray(b, float)
    ids, out = np.arange(len(a)), None
    tol = np.array(np.broadcast_to(np.asarray(tol, float), a.shape))  # per interval
    for _ in range(30):
        mid = 0.5 * (a + b)
        u = np.concatenate([a[:, None] + (b - a)[:, None] * s, a[:, None] + (mid - a)[:, None] * s,
                            mid[:, None] + (b - mid)[:, None] * s], axis=1)  # (p, 3n)
        v = f(u.ravel(), np.repeat(ids, 3 * n)).reshape(u.shape + (-1,))  # (p, 3n, k)
        whole = 0.5 * (b - a)[:, None] * np.einsum("pnk,n->pk", v[:, :n], w)
        halves = 0.25 * (b - a)[:, None] * (np.einsum("pnk,n->pk", v[:, n:2 * n], w)
                                            + np.einsum("pnk,n->pk", v[:, 2 * n:], w))
        if out is None:
            out = np.zeros((len(a), v.shape[2]))
        bad = np.abs(halves - whole).max(axis=1) > tol[ids]
        np.add.at(out, ids[~bad], halves[~bad])
        if not bad.any():
            return out
        a, b, ids = np.concatenate([a[bad], mid[bad]]), np.concatenate([mid[bad], b[bad]]), np.tile(ids[bad], 2)
        tol *= 0.5
    np.add.at(out, ids, halves[bad])  # as close as 30 halvings get
    return out


class _Hub:
    """One hub's geometry (numpy) and its shared vertices and edges (OCCT), built in steps."""

    def __init__(self, c, big_r, r, d, seam, sign, v_cut, origin, tilt):
        self.m = len(d)
        r = np.broadcast_to(np.asarray(r, float), (self.m,)).copy()
        if not (r < big_r).all():
            raise NotDirect("the node sphere is not larger than its bars")
        self.c, self.big_r, self.r, self.d, self.seam, self.sign, self.v_cut = c, big_r, r, d, seam, sign, v_cut
        self.mixed = bool(np.ptp(r) > 0)  # bars of different radii: quartic bar-bar curves, numeric breaks
        self.a = sign[:, None] * d  # outward directions
        self.y = np.cross(d, seam)
        self.h = np.sqrt(big_r ** 2 - r ** 2)  # per bar: where its cylinder leaves the sphere
        self.tilt = tilt
        # A cut plane (through the axis at v_cut, tilted by alpha) is |v_cut| cos(alpha) from the centre.
        if np.any(sign * v_cut * r / np.sqrt(r ** 2 + (tilt ** 2).sum(axis=1)) <= big_r):
            raise NotDirect("a cut lies inside the node sphere")
        self.cb, self.ub = bumps(self.a, seam, self.y, r)
        self.cos = np.clip(self.a @ self.a.T, -1.0, 1.0)
        self.sin = np.sqrt(1.0 - self.cos ** 2)
        np.fill_diagonal(self.sin, 1.0)  # a bar has no bump on itself (masked in _bump)
        (z, x), self.clear = _sphere_frame(self.a, self.h / big_r)
        self.sph = _Surface(c, x, z, big_r, sphere=True)
        self.surfaces = [_Surface(origin[k], seam[k], d[k], r[k], sphere=False) for k in range(self.m)]
        self.v0 = np.einsum("ij,ij->i", origin - c, d)  # a surface's v is the distance along d from c, minus v0
        self.hb = _HubBuilder()
        extra, self.seam_breaks = self._breaks()
        if self.mixed:
            self.pieces = [_merged_pieces(self._breaks_mixed(k, np.array(extra[k])), np.array(extra[k]),
                                          lambda u, k=k: self.candidates(k, u)) for k in range(self.m)]
        else:
            self.pieces = [_pieces(self.h[0], self.cb[k], self.ub[k], np.array(extra[k])) for k in range(self.m)]
        k, u = np.repeat(np.arange(self.m), 64), np.tile(np.linspace(0, _TWO_PI, 64), self.m)
        if (self.envelopes(k, u) >= sign[k] * self.cuts_at(k, u)).any():
            raise NotDirect("a cut disk is not clear of the other bars")
        self._vertices()

    def build(self, volumes: bool):
        """The hub's faces (:func:`hub_faces`) built in steps: a generator that yields its batches of
        pcurves to fit (curves, t0, t1, surfaces, u_lo as :func:`_fit_all` takes them; the ellipse
        arcs on their bars, then the circle arcs on the sphere), is sent their fits (a curve that
        does not fit as its :class:`NotDirect`) and returns what :func:`hub_faces` returns."""
        bottoms, arcs = yield from self.envelope_edges()
        faces, cuts = self.bar_faces(bottoms)
        sphere = yield from self.sphere_faces(arcs)
        if volumes:
            return faces + sphere, cuts, np.concatenate([self.bar_volumes(), self.sphere_volumes])
        return faces + sphere, cuts

    def point(self, k: int, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Points of bar k's cylinder at angles u and outward distances w."""
        return self.c + w[:, None] * self.a[k] + self.r[k] * (np.cos(u)[:, None] * self.seam[k]
                                                              + np.sin(u)[:, None] * self.y[k])

    def cut_at(self, k: int, u: np.ndarray) -> np.ndarray:
        """Where bar k's cut meets its cylinder at angles u: mm along d from the centre."""
        return self.v_cut[k] + self.tilt[k, 0] * np.cos(u) + self.tilt[k, 1] * np.sin(u)

    def envelope(self, k: int, u) -> np.ndarray:
        return self.candidates(k, u if isinstance(u, np.ndarray) and u.ndim == 1 else np.atleast_1d(u)).max(axis=1)

    def envelopes(self, k: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(n,) :meth:`envelope` of bar k[i] at angle u[i], for many bars at once (the same numbers)."""
        if not self.mixed:
            bump = self.cb[k] * np.cos(u[:, None] - self.ub[k])
        else:
            bump = self._bump(k[:, None], np.arange(self.m)[None, :], u[:, None])
        return np.maximum(self.h[k], _max_last(bump))

    def cuts_at(self, k: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(n,) :meth:`cut_at` of bar k[i] at angle u[i] (the same numbers)."""
        return self.v_cut[k] + self.tilt[k, 0] * np.cos(u) + self.tilt[k, 1] * np.sin(u)

    def candidates(self, k: int, u: np.ndarray) -> np.ndarray:
        """(len(u), m + 1) the heights bar k's envelope takes the largest of at angles u: column 0 the
        sphere's h_k, then every bar's bump (-inf where it has none)."""
        if not self.mixed:
            return envelope_value(u, self.h[k], self.cb[k], self.ub[k])
        j = np.arange(self.m)
        out = np.empty((len(u), self.m + 1))
        out[:, 0] = self.h[k]
        out[:, 1:] = self._bump(k, np.broadcast_to(j, (len(u), self.m)), u[:, None])
        return out

    def _bump(self, k: int, j: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Bar j's bump on bar k at angles u (arrays broadcast): the outward distance w up to which
        bar k's cylinder is inside bar j's, -inf where it is not (or only behind the node).

        A point w a_k + r_k e(u) (from the centre) is within r_j of bar j's axis when
        w^2 sin^2 - 2 w r_k sin cos cos(phi) + r_k^2 (1 - sin^2 cos^2(phi)) <= r_j^2 (theta the
        bars' angle, phi = u - u_kj), so between the roots
        w = (r_k cos(theta) cos(phi) +- sqrt(r_j^2 - r_k^2 sin^2(phi))) / sin(theta). The upper one
        is the bump where it lies on bar j's side of the node (equal radii: r cot(theta/2) cos(phi),
        the ellipse); :meth:`_breaks_mixed` refuses a hub where the lower one leaves the sphere.
        """
        rk, rj = self.r[k], self.r[j]
        ct, st, phi = self.cos[k, j], self.sin[k, j], u - self.ub[k, j]
        cp = np.cos(phi)
        disc = rj ** 2 - (rk * np.sin(phi)) ** 2
        with np.errstate(invalid="ignore", divide="ignore"):
            w = (rk * ct * cp + np.sqrt(np.maximum(disc, 0.0))) / st
            ahead = w * ct + rk * st * cp > 0  # along bar j from the node
        return np.where((disc >= 0) & ahead & (j != k), w, -np.inf)

    _SAMPLES = 1024
    """Angles at which :meth:`_breaks_mixed` looks for two bumps crossing before refining them."""

    def _breaks_mixed(self, k: int, extra: np.ndarray) -> np.ndarray:
        """Candidate breakpoints of bar k's envelope when the node's bars differ in radius.

        Where bar j's bump meets the sphere's circle (w = h_k) is a point of the
        sphere on both caps' planes (x . a_k = h_k, x . a_j = h_j), in closed
        form; where two bumps cross is found on ``_SAMPLES`` angles and refined
        by bisection to rounding. Raises :class:`NotDirect` where the lower root
        of a bump leaves the sphere (a thinner bar's patch on a thicker one whose
        edge lies outside the sphere: a hole in the bar's face).
        """
        m, h, big_r = self.m, self.h, self.big_r
        cand = [np.zeros(1), extra]
        # Triple points with the sphere: x = alpha a_k + beta a_j +- gamma n.
        j = np.array([i for i in range(m) if i != k], int)
        ct, st2 = self.cos[k, j], 1.0 - self.cos[k, j] ** 2
        alpha, beta = (h[k] - ct * h[j]) / st2, (h[j] - ct * h[k]) / st2
        gamma2 = big_r ** 2 - (alpha * h[k] + beta * h[j])
        ok = gamma2 > 0
        if ok.any():
            j, alpha, beta, gamma = j[ok], alpha[ok], beta[ok], np.sqrt(gamma2[ok])
            n = np.cross(self.a[k], self.a[j])
            n /= np.linalg.norm(n, axis=1)[:, None]
            base = alpha[:, None] * self.a[k] + beta[:, None] * self.a[j] - h[k] * self.a[k]
            for sgn in (1.0, -1.0):
                q = base + sgn * gamma[:, None] * n  # from the circle's centre, in its plane
                u = np.arctan2(q @ self.y[k], q @ self.seam[k])
                upper = self._bump(k, j, u)
                if (np.abs(upper - h[k]) > 1e-9 * big_r).any():
                    raise NotDirect("a thinner bar's patch on a thicker one leaves the node sphere")
                cand.append(u)
        # A thinner bar j meets bar k's cylinder in a closed patch (|sin(phi)| <= r_j / r_k), whose
        # ends (both roots equal) must lie inside the sphere or behind the node.
        j = np.nonzero(self.r < self.r[k])[0]
        if len(j):
            half = np.arcsin(self.r[j] / self.r[k])
            phi = np.concatenate([half, -half, np.pi - half, np.pi + half])
            j = np.tile(j, 4)
            ct, st, cp = self.cos[k, j], self.sin[k, j], np.cos(phi)
            w = self.r[k] * ct * cp / st
            if ((w > h[k] - 1e-9 * big_r) & (w * ct + self.r[k] * st * cp > 0)).any():
                raise NotDirect("a thinner bar's patch on a thicker one leaves the node sphere")
        # Where two bumps cross, above the circle.
        u = np.linspace(0.0, _TWO_PI, self._SAMPLES + 1)
        vals = self.candidates(k, u)[:, 1:]  # (n, m)
        jl = [(a, b) for a in range(m) for b in range(a + 1, m) if k not in (a, b)]
        if jl:
            ja, jb = np.array(jl).T
            with np.errstate(invalid="ignore"):  # -inf - -inf: neither bump there
                f = vals[:, ja] - vals[:, jb]  # (n, pairs)
            both = np.isfinite(f)
            high = np.maximum(vals[:, ja], vals[:, jb]) > h[k]
            change = both[:-1] & both[1:] & (high[:-1] | high[1:]) & (np.sign(f[:-1]) != np.sign(f[1:]))
            at, pair = np.nonzero(change)
            if len(at):
                lo, hi, a, b = u[at], u[at + 1], ja[pair], jb[pair]
                f_lo = np.sign(f[at, pair])
                ab, n_at = np.concatenate([a, b]), len(at)
                for _ in range(60):
                    mid = 0.5 * (lo + hi)
                    both = self._bump(k, ab, np.concatenate([mid, mid]))  # bumps a and b at once
                    same = np.sign(both[:n_at] - both[n_at:]) == f_lo
                    new_lo, new_hi = np.where(same, mid, lo), np.where(same, hi, mid)
                    if np.array_equal(new_lo, lo) and np.array_equal(new_hi, hi):
                        break  # at rounding: every further step would change nothing
                    lo, hi = new_lo, new_hi
                cand.append(0.5 * (lo + hi))
        return np.concatenate(cand)

    def _breaks(self) -> tuple[list[list[float]], list[tuple[int, float]]]:
        """Extra breakpoints of each bar's envelope, and the sphere-seam crossings among them.

        Every bar's seam point (u = 0) on an ellipse must be a vertex of the other
        bar of that ellipse too. And where the sphere's seam half-circle has to
        cross a face (``not self.clear``), it meets cap circles outside the other
        caps: the arcs break there.
        """
        extra: list[list[float]] = [[] for _ in range(self.m)]
        for k in range(self.m):
            vals = self.candidates(k, np.zeros(1))[0]
            j = int(np.argmax(vals)) - 1
            if j != _H:
                q = self.point(k, np.zeros(1), vals[j + 1:j + 2])[0] - self.c
                extra[j].append(float(np.mod(np.arctan2(q @ self.y[j], q @ self.seam[j]), _TWO_PI)))
        crossings: list[tuple[int, float]] = []
        if self.clear:
            return extra, crossings
        sy, sx = self.sph.y, self.sph.x
        for k in range(self.m):
            r, h = self.r[k], self.h[k]
            # q(u) = h a_k + r (cos u X + sin u Y) on the half-plane q . y_s = 0, q . x_s > 0.
            aa, bb, cc = r * self.seam[k] @ sy, r * self.y[k] @ sy, h * self.a[k] @ sy
            rho = np.hypot(aa, bb)
            if abs(cc) >= rho:
                continue
            for u in np.mod(np.arctan2(bb, aa) + np.array([1.0, -1.0]) * np.arccos(-cc / rho), _TWO_PI):
                on_x = (h * self.a[k] + r * (np.cos(u) * self.seam[k] + np.sin(u) * self.y[k])) @ sx > 0
                if on_x and self.envelope(k, u)[0] <= h + 1e-12:
                    extra[k].append(float(u))
                    crossings.append((k, float(u)))
        return extra, crossings

    def _vertices(self) -> None:
        """One vertex per piece start, merged across bars (a triple point is found from two or three)."""
        starts = [(k, p[0]) for k in range(self.m) for p in self.pieces[k]]
        k = np.array([k for k, _ in starts])
        u = np.array([u for _, u in starts])
        w = self.envelopes(k, u)
        xyz = self.c + w[:, None] * self.a[k] + self.r[k][:, None] * (np.cos(u)[:, None] * self.seam[k]
                                                                     + np.sin(u)[:, None] * self.y[k])
        tol = 1e-6 * max(1.0, float(self.r.max()))
        close = ((xyz[:, None, :] - xyz[None, :, :]) ** 2).sum(axis=2) <= tol * tol  # a few dozen points
        # Groups of close points (chains of them), each known by its first point, numbered in that order.
        root = list(range(len(xyz)))

        def first(i: int) -> int:
            while root[i] != i:
                i = root[i]
            return i

        for i, j in zip(*np.nonzero(np.triu(close, 1))):
            a, b = first(int(i)), first(int(j))
            root[max(a, b)] = min(a, b)
        root = [first(i) for i in range(len(xyz))]
        vid = {r: self.hb.vertex(xyz[r]) for r in sorted(set(root))}
        self._at = {s: vid[root[i]] for i, s in enumerate(starts)}

    def vertex_at(self, k: int, u: float) -> int:
        """The vertex of bar ``k``'s piece starting at angle ``u``: found within 1e-9 rad, since a seam
        break computed apart from the pieces may land on 2e-16 for a start at 0 (or 2 pi for 0)."""
        u = 0.0 if u >= _TWO_PI else u
        found = self._at.get((k, u))
        if found is not None:
            return found
        starts = [(abs((s - u + np.pi) % _TWO_PI - np.pi), s) for kk, s in self._at if kk == k]
        gap, start = min(starts)
        if gap > 1e-9:
            raise KeyError((k, u))
        return self._at[(k, start)]

    def envelope_edges(self):
        """Per bar, its envelope's edges in increasing u (edge, forward); and the sphere's circle arcs
        (edge, curve, u0, u1, walked forward by the sphere). A step of :meth:`build` (yields its
        ellipse arcs' fits)."""
        hb, c = self.hb, self.c
        # First which ellipse arcs to make, each from the first of its two bars to meet it (the
        # other uses it back), so that their pcurves are fitted in one batch; then the edges. The
        # thinner bars come first: a curve between bars of different radii takes its parameter
        # from the thinner one, on which it has no vertical tangent.
        made, open_arcs = [], {}
        steps: list[list] = [[] for _ in range(self.m)]  # per bar: (u0, u1, va, vb, ellipse arc made or None)
        for k in np.argsort(self.r, kind="stable").tolist():
            for u0, u1, j in self.pieces[k]:
                va, vb = self.vertex_at(k, u0), self.vertex_at(k, u1)
                arc = None
                if j != _H:
                    key = (min(k, j), max(k, j), min(va, vb), max(va, vb))
                    if key in open_arcs:
                        arc = open_arcs.pop(key)
                    else:
                        arc = open_arcs[key] = len(made)
                        made.append((k, j, u0, u1, va, vb))
                steps[k].append((u0, u1, va, vb, arc))
        if open_arcs:
            raise NotDirect(f"{len(open_arcs)} ellipse arcs were found from one bar only")
        conic = [self.r[m[0]] == self.r[m[1]] for m in made]
        fits = iter((yield from self._fit_ellipses([m for m, e in zip(made, conic) if e])))
        ellipses = [self._ellipse_edge(*m, next(fits)) if e else self._quartic_edge(*m) for m, e in zip(made, conic)]
        bottoms, arcs = [], []
        for k in range(self.m):
            chain = []
            for u0, u1, va, vb, arc in steps[k]:
                if arc is not None:  # forward from the bar that made it
                    chain.append((ellipses[arc], made[arc][4] == va))
                    continue
                r, h = self.r[k], self.h[k]
                curve = _Curve(c + h * self.a[k], r * self.seam[k], r * self.y[k])
                e = hb.edge(curve.geom, u0, u1, va, vb)
                hb.pcurve(e, Geom2d_Line(gp_Pnt2d(0.0, self.sign[k] * h - self.v0[k]), gp_Dir2d(1.0, 0.0)),
                          self.surfaces[k])
                # The sphere walks it the other way round from this bar's face
                # (which walks it forward, u0 -> u1, when the bar points away).
                arcs.append((e, curve, u0, u1, self.sign[k] < 0))
                chain.append((e, True))
            bottoms.append(chain)
        return bottoms, arcs

    def _fit_ellipses(self, made: list[tuple]):
        """The curve, parameter range and pcurve on bar k of every ellipse arc (k, j, u0, u1, ...) in
        ``made``, the pcurves fitted in one batch (yielded, see :meth:`build`)."""
        curves, t0s, t1s = [], [], []
        for k, j, u0, u1, *_ in made:
            uk = self.ub[k, j]
            xk = np.cos(uk) * self.seam[k] + np.sin(uk) * self.y[k]
            yk = -np.sin(uk) * self.seam[k] + np.cos(uk) * self.y[k]
            # In bar k's frame: parameter t = u - u_kj, outward distance c_kj cos t.
            curves.append(_Curve(self.c, self.r[k] * xk + self.cb[k, j] * self.a[k], self.r[k] * yk))
            # OCCT keeps a periodic curve's edge range in [0, 2 pi); so must the pcurves.
            t0s.append(float(np.mod(u0 - uk, _TWO_PI)))
            t1s.append(t0s[-1] + (u1 - u0))
        # Its u is t + u0 - t0.
        fits = _fitted((yield (curves, np.array(t0s), np.array(t1s), [self.surfaces[m[0]] for m in made],
                               np.array([m[2] for m in made]) - 1e-9)))
        return [(curve, t0, t1, pc) for curve, t0, t1, (pc, _) in zip(curves, t0s, t1s, fits)]

    def _ellipse_edge(self, k: int, j: int, u0: float, u1: float, va: int, vb: int, fit: tuple) -> TopoDS_Edge:
        """The arc u0..u1 of bar j's ellipse on bar k, with its pcurves on both bars; ``fit`` is its
        curve, parameter range and pcurve on bar k (:meth:`_fit_ellipses`)."""
        curve, t0, t1, pc_k = fit
        e = self.hb.edge(curve.geom, t0, t1, va, vb)
        self.hb.pcurve(e, pc_k, self.surfaces[k])
        uj0 = [p[0] for p in self.pieces[j]
               if p[2] == k and {self.vertex_at(j, p[0]), self.vertex_at(j, p[1])} == {va, vb}]
        if len(uj0) != 1:
            raise NotDirect(f"bar {j} does not share the ellipse arc of bar {k}")
        # The ellipse lies in the bisector plane, which mirrors bar k onto bar j: on bar j
        # too its u runs linearly (slope +-1) in t and its outward distance is c cos t, so
        # bar j's pcurve is bar k's under an affine map (exact on the B-spline poles).
        ends = self.surfaces[j].uv(curve(np.array([t0, 0.5 * (t0 + t1), t1])), uj0[0] - 1e-6)
        slope = (ends[2, 0] - ends[0, 0]) / (t1 - t0)
        offset = ends[0, 0] - slope * t0
        if abs(abs(slope) - 1.0) > 1e-9 or abs(ends[1, 0] - slope * 0.5 * (t0 + t1) - offset) > 1e-9:
            raise NotDirect("an ellipse arc is not mirrored between its bars")
        sv = self.sign[j] / self.sign[k]
        pc_j = _mapped(pc_k, slope, offset - slope * (u0 - t0), sv, sv * self.v0[k] - self.v0[j])
        self.hb.pcurve(e, pc_j, self.surfaces[j])
        return e

    def _quartic_edge(self, k: int, j: int, u0: float, u1: float, va: int, vb: int) -> TopoDS_Edge:
        """The arc u0..u1 of bar j's bump on the thinner bar k (where their cylinders of different radii
        meet, a quartic): its 3D curve a B-spline through the exact points (to ``FIT_ERROR_MM``, its
        parameter bar k's angle u), its pcurves on both bars fitted to the exact points."""
        def points(t: np.ndarray) -> np.ndarray:
            t = np.asarray(t, float)
            return self.point(k, t, self._bump(k, np.full(t.shape, j), t))

        if not np.isfinite(self._bump(k, np.full(3, j), np.array([u0, 0.5 * (u0 + u1), u1]))).all():
            raise NotDirect("a bump arc leaves its bar")
        curve = _Sampled(points, _fit_3d(points, u0, u1))
        e = self.hb.edge(curve.geom, u0, u1, va, vb)
        self.hb.pcurve(e, _fit(curve, u0, u1, self.surfaces[k], u0 - 1e-9)[0], self.surfaces[k])
        # On bar j the arc runs between the same vertices, u from where va is.
        uj = [p for p in self.pieces[j]
              if p[2] == k and {self.vertex_at(j, p[0]), self.vertex_at(j, p[1])} == {va, vb}]
        if len(uj) != 1:
            raise NotDirect(f"bar {j} does not share the bump arc of bar {k}")
        start = uj[0][0] if self.vertex_at(j, uj[0][0]) == va else uj[0][1]
        self.hb.pcurve(e, _fit(curve, u0, u1, self.surfaces[j], start - 1e-6)[0], self.surfaces[j])
        return e

    def _cut_edge(self, k: int) -> tuple[TopoDS_Edge, int]:
        """Bar k's cut edge and its vertex (at u = 0): a circle with an exact line pcurve, or, tilted by
        (s, t), the ellipse where the plane meets the cylinder, its parameter u - phi (phi the tilt's
        azimuth), pcurve fitted."""
        hb, d, seam, y, r, surf = self.hb, self.d[k], self.seam[k], self.y[k], self.r[k], self.surfaces[k]
        (s, t), centre = self.tilt[k], self.c + float(self.v_cut[k]) * d
        if s == 0.0 and t == 0.0:
            curve = _Curve(centre, r * seam, r * y)
            vc = hb.vertex(curve(np.zeros(1))[0])
            e = hb.edge(curve.geom, 0.0, _TWO_PI, vc, vc)
            hb.pcurve(e, Geom2d_Line(gp_Pnt2d(0.0, float(self.v_cut[k]) - self.v0[k]), gp_Dir2d(1.0, 0.0)), surf)
            return e, vc
        phi, rho = float(np.arctan2(t, s)), float(np.hypot(s, t))
        along = np.cos(phi) * seam + np.sin(phi) * y  # points at angle u = phi + tau: c + cos tau p + sin tau q
        curve = _Curve(centre, r * along + rho * d, r * (-np.sin(phi) * seam + np.cos(phi) * y))
        tau0 = float(np.mod(-phi, _TWO_PI))  # u = 0
        vc = hb.vertex(curve(np.array([tau0]))[0])
        e = hb.edge(curve.geom, tau0, tau0 + _TWO_PI, vc, vc)
        hb.pcurve(e, _fit(curve, tau0, tau0 + _TWO_PI, surf, -1e-9)[0], surf)
        return e, vc

    def bar_faces(self, bottoms) -> tuple[list[TopoDS_Face], list[TopoDS_Edge]]:
        """Each bar's face, the annulus between its envelope and its cut (seam edge at u = 0)."""
        hb, faces, cuts = self.hb, [], []
        for k in range(self.m):
            d, seam, r, surf = self.d[k], self.seam[k], self.r[k], self.surfaces[k]
            v_env = self.sign[k] * float(self.envelope(k, 0.0)[0])
            v_top = float(self.cut_at(k, np.zeros(1))[0])  # the cut at u = 0, where the seam edge meets it
            cut, vc = self._cut_edge(k)
            ve = self.vertex_at(k, 0.0)
            lo, hi = (ve, vc) if v_env < v_top else (vc, ve)
            line = Geom_Line(gp_Lin(_pnt(self.c + r * seam), _dir(d)))
            seam_edge = hb.edge(line, min(v_env, v_top), max(v_env, v_top), lo, hi)
            hb.b.UpdateEdge(seam_edge, Geom2d_Line(gp_Pnt2d(_TWO_PI, -self.v0[k]), gp_Dir2d(0.0, 1.0)),
                            Geom2d_Line(gp_Pnt2d(0.0, -self.v0[k]), gp_Dir2d(0.0, 1.0)), surf.geom,
                            TopLoc_Location(), TOLERANCE_MM)
            # Counter-clockwise in (u, v): bottom left to right, up at u = 2 pi, top right to left, down at u = 0.
            if self.sign[k] > 0:
                loop = bottoms[k] + [(seam_edge, True), (cut, False), (seam_edge, False)]
            else:
                top = [(e, not fwd) for e, fwd in reversed(bottoms[k])]
                loop = [(cut, True), (seam_edge, True)] + top + [(seam_edge, False)]
            faces.append(hb.face(surf, [loop]))
            cuts.append(cut)
        return faces, cuts

    def bar_volumes(self) -> np.ndarray:
        """(m,) what each bar's face adds to the volume of a solid it bounds, (1/3) of the flux of x
        through it (x from the origin, mm^3), as BRepGProp integrates a face, in closed form.

        A point of bar k's cylinder is x = c + w a_k + r_k e(u), its outward normal
        e(u) and dA = r_k du dw, so the face between the envelope E(u) and the cut
        W(u) adds (r_k / 3) int (c . e(u) + r_k) (W(u) - E(u)) du: Gauss-Legendre
        on every envelope piece, where E is smooth (:func:`_integrate`, to 1e-9 mm^3).
        """
        cs = np.array([float(self.c @ self.seam[k]) for k in range(self.m)])
        cy = np.array([float(self.c @ self.y[k]) for k in range(self.m)])
        ends = np.array([p[:2] for k in range(self.m) for p in self.pieces[k]])
        bar = np.repeat(np.arange(self.m), [len(p) for p in self.pieces])  # each piece's bar
        tol = np.array([1e-9 / len(p) for p in self.pieces])[bar]

        def f(u, i):
            k = bar[i]
            return (np.cos(u) * cs[k] + np.sin(u) * cy[k] + self.r[k]) * (self.sign[k] * self.cuts_at(k, u)
                                                                         - self.envelopes(k, u))

        per_piece = _integrate(f, ends[:, 0], ends[:, 1], tol)
        first = np.concatenate([[0], np.cumsum([len(p) for p in self.pieces])])
        return np.array([self.r[k] / 3.0 * per_piece[first[k]:first[k + 1]].sum() for k in range(self.m)])

    def sphere_faces(self, arcs):
        """The sphere's faces: the circle arcs, plus (when the seam crosses a face) the seam's stretches
        in the face and the south pole's degenerate edge, chained in the (u, v) plane, face on the left.
        A step of :meth:`build` (yields the arcs' fits)."""
        sph, uses = self.sph, []
        # No arc crosses the seam inside: its middle fixes its u.
        fits = _fitted((yield ([a[1] for a in arcs], np.array([a[2] for a in arcs]), np.array([a[3] for a in arcs]),
                               [sph] * len(arcs), None)))
        for (e, curve, u0, u1, forward), (pc, uv) in zip(arcs, fits):
            if uv[:, 0].min() < -1e-9 or uv[:, 0].max() > _TWO_PI + 1e-9:
                raise NotDirect("a sphere arc crosses the seam")
            self.hb.pcurve(e, pc, sph)
            uses.append((e, forward, uv if forward else uv[::-1]))
        if not self.clear:
            uses += _seam_edges(self.hb, sph, [self.vertex_at(k, u) for k, u in self.seam_breaks],
                                south_in_face=(self.a @ -sph.z - self.h / self.big_r).max() <= 0)
        loops = _chain(uses)
        outer = [lp for lp in loops if _polygon_area(lp[1]) > 0]
        holes = [lp for lp in loops if _polygon_area(lp[1]) <= 0]
        wires: list[list] = [[lp[0]] for lp in outer]
        members: list[list] = [list(lp[2]) for lp in outer]
        areas = [_polygon_area(lp[1]) for lp in outer]
        for loop, uv, idx in holes:
            around = [i for i, lp in enumerate(outer) if _inside(uv[0], lp[1])]
            if not around:
                raise NotDirect("a sphere hole lies in no face")
            wires[min(around, key=lambda i: areas[i])].append(loop)
            members[min(around, key=lambda i: areas[i])] += idx
        flux = self._use_fluxes(arcs, uses)
        big_r, frame = self.big_r, np.stack([sph.x, sph.y, sph.z])
        # (1/3) int (x . n) dA with x = c + R n: (1/3) (c . int n dA + R area).
        self.sphere_volumes = np.array([(big_r ** 2 * self.c @ (flux[m, 1:].sum(axis=0) @ frame)
                                         + big_r ** 3 * flux[m, 0].sum()) / 3.0 for m in members])
        return [self.hb.face(sph, w) for w in wires]

    def _use_fluxes(self, arcs, uses) -> np.ndarray:
        """(len(uses), 4) each sphere edge use's share of its face's area and vector area, by Green's
        theorem in the sphere's (u, v) plane (the face on the left): the line integrals of
        -sin v du (area / R^2) and of cos^2 v sin u dv, -cos^2 v cos u dv, -sin^2 v du / 2 (the
        vector area / R^2 in the sphere's frame). On a circle arc they are integrated in its own
        parameter; on the seam u is 0 or 2 pi and on the pole's degenerate edge v = -pi/2."""
        sph, out = self.sph, np.zeros((len(uses), 4))
        frame = np.stack([sph.x, sph.y, sph.z])
        big_r = self.big_r
        if arcs:  # all arcs at once, in the sphere's frame
            offset = np.stack([a[1].centre - sph.centre for a in arcs]) @ frame.T
            p, q = (np.stack([getattr(a[1], name) for a in arcs]) @ frame.T for name in ("p", "q"))

            def f(t, i):
                cos, sin = np.cos(t)[:, None], np.sin(t)[:, None]
                x = offset[i] + cos * p[i] + sin * q[i]  # (a, b, z)
                dx = -sin * p[i] + cos * q[i]
                a, b, z = x.T
                du = (a * dx[:, 1] - b * dx[:, 0]) / (a * a + b * b)
                dz = dx[:, 2]
                return np.stack([-z / big_r * du, b * dz / big_r ** 2, -a * dz / big_r ** 2,
                                 -0.5 * (z / big_r) ** 2 * du], axis=1)

            sign = np.array([1.0 if a[4] else -1.0 for a in arcs])
            out[:len(arcs)] = sign[:, None] * _integrate(f, np.array([a[2] for a in arcs]),
                                                         np.array([a[3] for a in arcs]), 1e-12)
        for n in range(len(arcs), len(uses)):
            (ua, va), (ub, vb) = uses[n][2][0], uses[n][2][-1]
            if va == vb:  # the degenerate edge at the south pole, u from ua to ub
                out[n] = [-np.sin(va) * (ub - ua), 0.0, 0.0, -0.5 * np.sin(va) ** 2 * (ub - ua)]
            else:  # a seam stretch: only -cos^2 v cos u dv
                out[n, 2] = -np.cos(ua) * ((vb - va) / 2 + (np.sin(2 * vb) - np.sin(2 * va)) / 4)
        return out
