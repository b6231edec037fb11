"""Pictures of a design, drawn headless with matplotlib (Agg) into PNG bytes.

``preview_png``: the parts on the skin, two views (from the dorsal side and
from the side); ``stress_png``: the bars coloured by their stress under
``bending`` (supports and loaded nodes marked); ``holes_png``: the hole-size
histogram; ``tradeoff_png``: the design-by-target search.

Views are orthographic projections on the limb frame (axis ``a`` to the
right; dorsal view: lateral ``e`` up, looking along ``-d``; side view: dorsal
``d`` up, looking along ``e``). The preview's triangles are drawn into one
image per view through a depth buffer (:func:`raster`, numpy), the stress
view's bars as lines by depth order (painter's algorithm); the figures have
fixed layouts; the same input gives the same image. PNGs carry no software
or time stamp.
"""

from __future__ import annotations

import io
import math
import multiprocessing
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from ..brep.workers import default_workers, fork_pool  # noqa: E402

DPI = 100
SKIN = np.array([0.82, 0.80, 0.78])
PART_COLOURS = {"top": np.array([0.90, 0.55, 0.20]), "bottom": np.array([0.25, 0.52, 0.85])}


def _png(fig) -> bytes:
    buf = io.BytesIO()
    # zlib level 3: half the time of the default 6, 5 % larger
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None}, pil_kwargs={"compress_level": 3})
    plt.close(fig)
    return buf.getvalue()


def view_bases(axis: np.ndarray, dorsal: np.ndarray) -> dict[str, np.ndarray]:
    """Rows (screen x, screen y, towards the viewer) of the two views, unit vectors."""
    a = np.asarray(axis, float)
    d = np.asarray(dorsal, float)
    e = np.cross(d, a)
    return {"dorsal view": np.stack([a, e, d]), "side view": np.stack([a, d, -e])}


def _two_views(rows: tuple[float, float]) -> tuple:
    """A 12 x 4.8 in figure with two axes side by side at the fixed figure height ``rows`` (bottom,
    height; fractions): a fixed layout, since a layout engine costs more than drawing the views."""
    fig = plt.figure(figsize=(12, 4.8))
    bottom, height = rows
    axes = [fig.add_axes((left, bottom, 0.45, height)) for left in (0.045, 0.535)]
    return fig, axes


def _finish(ax, points2d: np.ndarray, title: str, pad: float | None = None) -> None:
    lo, hi = points2d.min(axis=0), points2d.max(axis=0)
    pad = 0.05 * float((hi - lo).max()) if pad is None else pad
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10, y=1.0)  # placed, not looked for: no axis labels are above it
    ax.set_xlabel("along the limb axis, mm", fontsize=8)
    ax.tick_params(labelsize=7)


#: Pixels across a preview view (along the limb axis): a little more than the 540 px its axes get.
RASTER_WIDTH_PX = 600


def preview_png(skin, parts: dict, axis: np.ndarray, dorsal: np.ndarray, title: str = "") -> bytes:
    """The parts (``{name: trimesh}``) on the skin (trimesh or None), dorsal and side views."""
    job = PreviewJob(skin, parts, axis, dorsal, title, workers=1)
    try:
        return job.png()
    finally:
        job.close()


_VIEWS: dict[int, tuple] = {}
"""Per :class:`PreviewJob`, what its views are drawn from: forked workers inherit it (nothing is sent)."""


def _view_image(token: int, k: int) -> np.ndarray:
    vertices, faces, colours, views = _VIEWS[token]
    _, basis, lo, hi = views[k]
    return _shaded_image(vertices, faces, basis, colours, lo, hi)


class PreviewJob:
    """:func:`preview_png`, its views' images drawn in forked worker processes (as many as views, at
    most ``workers``; default :func:`splintcad.brep.workers.default_workers`) while the caller goes
    on; :meth:`png` makes the figure. The images are the same either way; with one worker, no
    fork or a worker that died, they are drawn here. :meth:`beside` runs another picture in a
    worker once it has drawn its view, so that it is drawn while :meth:`png` makes the figure here.
    :meth:`close` ends the workers."""

    def __init__(self, skin, parts: dict, axis: np.ndarray, dorsal: np.ndarray, title: str = "",
                 workers: int | None = None):
        self.parts, self.title = parts, title
        meshes = ([(skin.vertices, skin.faces, SKIN)] if skin is not None else []) + \
                 [(m.vertices, m.faces, PART_COLOURS.get(k, np.array([0.5, 0.7, 0.4]))) for k, m in parts.items()]
        # one depth test over all meshes together, so parts hide the skin behind them
        verts = np.vstack([np.asarray(v, float) for v, _, _ in meshes])
        offsets = np.cumsum([0] + [len(v) for v, _, _ in meshes])
        faces = np.vstack([np.asarray(f) + o for (_, f, _), o in zip(meshes, offsets)])
        colours = np.vstack([np.repeat(c[None, :], len(f), axis=0) for _, f, c in meshes])
        part_pts = np.vstack([np.asarray(m.vertices) for m in parts.values()]) if parts else verts
        views = [(name, basis, *_limits(part_pts @ basis[:2].T)) for name, basis in view_bases(axis, dorsal).items()]
        self._scene = (verts, faces, colours, views)
        self._token, self._pool, self._futures = id(self), None, None
        workers = min(default_workers() if workers is None else int(workers), len(views))
        if workers > 1 and "fork" in multiprocessing.get_all_start_methods():
            _VIEWS[self._token] = self._scene  # before the first submit: the workers fork then
            try:
                self._pool = fork_pool(workers)
                self._futures = [self._pool.submit(_view_image, self._token, k) for k in range(len(views))]
            except Exception:  # no workers to be had (a daemon process may not start any): all here
                self.close()

    def close(self) -> None:
        """End the workers (also when the picture is not wanted any more)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool, self._futures = None, None
        _VIEWS.pop(self._token, None)

    def _image(self, k: int) -> np.ndarray:
        verts, faces, colours, views = self._scene
        _, basis, lo, hi = views[k]
        return _shaded_image(verts, faces, basis, colours, lo, hi)

    def beside(self, picture, *args) -> Callable[[], bytes]:
        """``picture(*args)`` (a module-level function returning PNG bytes; its arguments are sent
        to the worker) in a worker after the views, or here when there are no workers; returns the
        call that gives its bytes (drawn here if the worker died)."""
        future = None
        if self._pool is not None:
            try:
                future = self._pool.submit(picture, *args)
            except Exception:  # the pool broke meanwhile: draw it here
                future = None

        def result() -> bytes:
            if future is not None:
                try:
                    return future.result()
                except BrokenProcessPool:
                    pass
            return picture(*args)
        return result

    def png(self) -> bytes:
        """The PNG bytes of the preview."""
        views = self._scene[3]
        images = []
        for k in range(len(views)):
            try:
                images.append(self._image(k) if self._futures is None else self._futures[k].result())
            except BrokenProcessPool:  # a worker died (out of memory, say): draw it here
                images.append(self._image(k))
        fig, axes = _two_views((0.10, 0.80))
        for ax, (name, _, lo, hi), image in zip(axes, views, images):
            _show(ax, image, lo, hi)
            _finish(ax, np.stack([lo, hi]), name, pad=0.0)
        fig.suptitle(self.title or "parts on the skin", fontsize=11)
        for label, c in PART_COLOURS.items():
            if label in self.parts:
                axes[1].plot([], [], "s", color=c, label=label)
        if self.parts:
            axes[1].legend(loc="upper right", fontsize=8)
        return _png(fig)


def _limits(points2d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A view's extent (mm): the points' box grown by 5 % of its larger side."""
    lo, hi = points2d.min(axis=0), points2d.max(axis=0)
    pad = 0.05 * float((hi - lo).max())
    return lo - pad, hi + pad


def _shaded_image(vertices, faces, basis, colours, lo, hi) -> np.ndarray:
    """The RGBA image (:func:`raster`) of the triangles seen along ``basis``, flat-shaded by their
    slant, over lo..hi (mm)."""
    p = vertices @ basis.T
    tri = p[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    ok = (normals[:, 2] > 0) & (norm > 0)  # closed, outward-wound meshes: only faces towards the viewer show
    shade = (0.35 + 0.65 * normals[ok, 2] / norm[ok])[:, None] * colours[ok]
    return raster(p, faces[ok], shade, lo, hi)


def _show(ax, image: np.ndarray, lo, hi) -> None:
    """An image of :func:`_shaded_image` drawn on ``ax`` over lo..hi (mm)."""
    top = lo[1] + image.shape[0] * (hi[0] - lo[0]) / image.shape[1]
    ax.imshow(image, extent=(lo[0], hi[0], lo[1], top), origin="lower", interpolation="antialiased")


#: Pixel rows of triangles (bounding-box pixels, an upper bound) a raster pass handles at once.
RASTER_CHUNK = 4_000_000


def raster(p: np.ndarray, faces: np.ndarray, colours: np.ndarray, lo: np.ndarray, hi: np.ndarray,
           width_px: int = RASTER_WIDTH_PX) -> np.ndarray:
    """(h, w, 4) RGBA image (uint8; transparent where no triangle is; row 0 at ``lo[1]``) of the
    triangles ``faces`` over the points ``p`` ((n, 3): screen x and y in mm, then depth, larger
    nearer), each filled with its colour ((m, 3), 0..1), over the box lo..hi (mm).

    A depth buffer, vectorised over all triangles at once: each triangle's
    span on every pixel row it crosses (at the pixels' centres), its depth
    plane evaluated at the pixels of the span, and each pixel given its
    nearest triangle (among equally near ones the first in ``faces``, so the
    same input gives the same image). No antialiasing, so neighbouring
    triangles leave no seams.
    """
    scale = width_px / float(hi[0] - lo[0])
    w, h = int(width_px), max(1, int(math.ceil(float(hi[1] - lo[1]) * scale)))
    xy = (np.asarray(p[:, :2], float) - lo) * scale  # pixel units, pixel (i, j) centred at (i + .5, j + .5)
    faces = np.asarray(faces, np.int64)
    x, y, z = xy[faces, 0], xy[faces, 1], np.asarray(p[:, 2], float)[faces]  # (m, 3) each
    area = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    ok = np.abs(area) > 1e-9  # a sliver of no area covers no pixel centre
    safe = np.where(ok, area, 1.0)
    # The depth plane z = z0 + gx (x - x0) + gy (y - y0) of each triangle.
    gx = ((z[:, 1] - z[:, 0]) * (y[:, 2] - y[:, 0]) - (z[:, 2] - z[:, 0]) * (y[:, 1] - y[:, 0])) / safe
    gy = ((x[:, 1] - x[:, 0]) * (z[:, 2] - z[:, 0]) - (x[:, 2] - x[:, 0]) * (z[:, 1] - z[:, 0])) / safe
    j0 = np.clip(np.ceil(y.min(axis=1) - 0.5), 0, h).astype(np.int64)
    j1 = np.clip(np.floor(y.max(axis=1) - 0.5), -1, h - 1).astype(np.int64)
    rows = np.where(ok, np.maximum(j1 - j0 + 1, 0), 0)
    width = np.minimum(np.ceil(x.max(axis=1) - x.min(axis=1)) + 1, w).astype(np.int64)
    ends = np.cumsum(rows * width)
    cuts = np.searchsorted(ends, np.arange(RASTER_CHUNK, int(ends[-1]) if len(ends) else 0, RASTER_CHUNK))
    zmin, zmax = z.min(axis=1), z.max(axis=1)
    # Corners by height, and the slopes dx/dy of the edges low-high, low-mid and mid-high.
    by_y = np.argsort(y, axis=1, kind="stable")
    sx, sy = np.take_along_axis(x, by_y, axis=1), np.take_along_axis(y, by_y, axis=1)
    run = sx[:, [2, 1, 2]] - sx[:, [0, 0, 1]]
    rise = sy[:, [2, 1, 2]] - sy[:, [0, 0, 1]]
    slope = np.where(rise > 0, run / np.where(rise > 0, rise, 1.0), 0.0)
    rgb = np.clip(np.rint(255 * np.asarray(colours, float)), 0, 255).astype(np.uint8)
    none = len(faces)  # owner of an empty pixel
    depth = np.full(w * h, -np.inf)
    owner = np.full(w * h, none, dtype=np.int64)
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(faces)]):  # a few chunks, each vectorised
        t = np.repeat(np.arange(a, b), rows[a:b])  # one entry per (triangle, pixel row)
        if not len(t):
            continue
        first = np.cumsum(rows[a:b]) - rows[a:b]
        j = j0[t] + np.arange(len(t)) - np.repeat(first, rows[a:b])
        yc = j + 0.5
        # The row's centre line crosses the long edge (lowest to highest corner) and one of the others.
        dy = yc - sy[t, 0]
        x_long = sx[t, 0] + dy * slope[t, 0]
        x_short = np.where(yc < sy[t, 1], sx[t, 0] + dy * slope[t, 1], sx[t, 1] + (yc - sy[t, 1]) * slope[t, 2])
        xl, xr = np.minimum(x_long, x_short), np.maximum(x_long, x_short)
        i0 = np.clip(np.ceil(xl - 0.5), 0, w).astype(np.int64)
        i1 = np.clip(np.floor(xr - 0.5), -1, w - 1).astype(np.int64)
        n = np.maximum(i1 - i0 + 1, 0)
        tt = np.repeat(t, n)  # one entry per covered pixel
        if not len(tt):
            continue
        i = np.repeat(i0, n) + np.arange(len(tt)) - np.repeat(np.cumsum(n) - n, n)
        jj = np.repeat(j, n)
        zt = z[tt, 0] + gx[tt] * (i + 0.5 - x[tt, 0]) + gy[tt] * (jj + 0.5 - y[tt, 0])
        zt = np.clip(zt, zmin[tt], zmax[tt])  # no overshoot on thin triangles
        pix = jj * w + i
        # Nearest per pixel; among equally near ones the first triangle (earlier chunks hold smaller ones).
        before = depth.copy()
        np.maximum.at(depth, pix, zt)
        owner[depth > before] = none
        best = zt == depth[pix]
        np.minimum.at(owner, pix[best], tt[best])
    image = np.zeros((h * w, 4), dtype=np.uint8)
    hit = owner < none
    image[hit, :3] = rgb[owner[hit]]
    image[hit, 3] = 255
    return image.reshape(h, w, 4)


def stress_png(nodes: np.ndarray, bars: np.ndarray, stress_mpa: np.ndarray, axis: np.ndarray, dorsal: np.ndarray,
               yield_mpa: float, loaded: np.ndarray = (), supports: np.ndarray = (), title: str = "") -> bytes:
    """Bars coloured by stress (MPa, colour scale 0 .. yield), two views of the near half each."""
    bases = view_bases(axis, dorsal)
    fig, axes = _two_views((0.30, 0.60))
    cmap = plt.get_cmap("inferno_r")
    norm = matplotlib.colors.Normalize(0.0, float(yield_mpa))
    for ax, (name, basis) in zip(axes, bases.items()):
        p = nodes @ basis.T
        seg = p[bars]
        depth = seg[:, :, 2].mean(axis=1)
        near = depth >= 0.5 * (p[:, 2].min() + p[:, 2].max())  # the half facing the viewer
        order = np.flatnonzero(near)[np.argsort(depth[near], kind="stable")]
        lc = LineCollection(seg[order, :, :2], colors=cmap(norm(stress_mpa[order])), linewidths=2.2,
                            capstyle="round")
        ax.add_collection(lc)
        if len(supports):
            ax.plot(p[supports, 0], p[supports, 1], "^", color="tab:green", ms=6, label="supports")
        if len(loaded):
            ax.plot(p[loaded, 0], p[loaded, 1], "v", color="tab:blue", ms=6, label="loaded")
        _finish(ax, p[:, :2], f"{name} (near half)")
    axes[1].legend(loc="lower right", fontsize=8)
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, cax=fig.add_axes((0.2, 0.12, 0.6, 0.035)), orientation="horizontal",
                 label="bar stress (von Mises), MPa; end of the scale = yield")
    fig.suptitle(title or "bar stress under bending", fontsize=11)
    return _png(fig)


def holes_png(bin_edges_mm: np.ndarray, counts: np.ndarray, closed: int, title: str = "") -> bytes:
    """Bar chart of open-hole sizes, with the closed holes as a separate bar."""
    fig, ax = plt.subplots(figsize=(7, 4))
    widths = np.diff(bin_edges_mm)
    ax.bar(bin_edges_mm[:-1], counts, width=widths, align="edge", color="tab:blue", edgecolor="white",
           label="open holes")
    ax.bar([-widths[0] if len(widths) else -1.0], [closed], width=widths[0] if len(widths) else 1.0,
           align="edge", color="tab:red", edgecolor="white", label="closed holes")
    ax.set_xlabel("hole size 2 (inradius - bar radius), mm (closed holes left of 0)")
    ax.set_ylabel("triangles")
    ax.set_title(title or "hole sizes", fontsize=11)
    ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.13, top=0.91)  # fixed: a layout engine costs more than the plot
    return _png(fig)


def tradeoff_png(rows: list[dict], chosen: dict | None, targets: dict, title: str = "") -> bytes:
    """The pairs explored: bending stiffness against weight, coloured by open area."""
    fig, ax = plt.subplots(figsize=(7, 4.8))
    w = np.array([r["weight_g"] for r in rows])
    k = np.array([r["bending_n_per_mm"] for r in rows])
    oa = np.array([100 * r["open_area_fraction"] for r in rows])
    sc = ax.scatter(w, k, c=oa, cmap="viridis", s=40, edgecolors="k", linewidths=0.4)
    for r in rows:
        ax.annotate(f"{r['spacing_mm']:g}/{r['bar_radius_mm']:g}", (r["weight_g"], r["bending_n_per_mm"]),
                    fontsize=6, xytext=(3, 3), textcoords="offset points")
    if chosen is not None:
        ax.scatter([chosen["weight_g"]], [chosen["bending_n_per_mm"]], s=160, facecolors="none",
                   edgecolors="tab:red", linewidths=2, label="chosen")
        ax.legend(fontsize=8)
    if targets.get("min_stiffness_n_per_mm") is not None:
        ax.axhline(targets["min_stiffness_n_per_mm"], color="tab:red", ls="--", lw=1)
    if targets.get("max_weight_g") is not None:
        ax.axvline(targets["max_weight_g"], color="tab:red", ls=":", lw=1)
    fig.colorbar(sc, ax=ax, label="open area, %")
    ax.set_xlabel("estimated weight, g")
    ax.set_ylabel("bending stiffness, N/mm")
    ax.set_title(title or "trade-off explored (labels: spacing / bar radius, mm)", fontsize=10)
    fig.tight_layout()
    return _png(fig)
