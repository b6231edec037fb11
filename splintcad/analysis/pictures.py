"""Pictures of a design, drawn headless with matplotlib (Agg) into PNG bytes.

``preview_png``: the parts on the skin, two views (from the dorsal side and
from the side); ``stress_png``: the bars coloured by their stress under
``bending`` (supports and loaded nodes marked); ``holes_png``: the hole-size
histogram; ``tradeoff_png``: the design-by-target search.

Views are orthographic projections on the limb frame (axis ``a`` to the
right; dorsal view: lateral ``e`` up, looking along ``-d``; side view: dorsal
``d`` up, looking along ``e``). The preview's triangles are painted far to
near into one image per view (:func:`raster`, Pillow), the stress view's
bars drawn as lines by depth order (painter's algorithm); the same input
gives the same image. PNGs carry no software or
time stamp.
"""

from __future__ import annotations

import io
import math

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

DPI = 100
SKIN = np.array([0.82, 0.80, 0.78])
PART_COLOURS = {"top": np.array([0.90, 0.55, 0.20]), "bottom": np.array([0.25, 0.52, 0.85])}


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def view_bases(axis: np.ndarray, dorsal: np.ndarray) -> dict[str, np.ndarray]:
    """Rows (screen x, screen y, towards the viewer) of the two views, unit vectors."""
    a = np.asarray(axis, float)
    d = np.asarray(dorsal, float)
    e = np.cross(d, a)
    return {"dorsal view": np.stack([a, e, d]), "side view": np.stack([a, d, -e])}


def _finish(ax, points2d: np.ndarray, title: str, pad: float | None = None) -> None:
    lo, hi = points2d.min(axis=0), points2d.max(axis=0)
    pad = 0.05 * float((hi - lo).max()) if pad is None else pad
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("along the limb axis, mm", fontsize=8)
    ax.tick_params(labelsize=7)


#: Pixels across a preview view (along the limb axis); drawn smoothed to the axes' size.
RASTER_WIDTH_PX = 900


def preview_png(skin, parts: dict, axis: np.ndarray, dorsal: np.ndarray, title: str = "") -> bytes:
    """The parts (``{name: trimesh}``) on the skin (trimesh or None), dorsal and side views."""
    bases = view_bases(axis, dorsal)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), layout="constrained")
    meshes = ([(skin.vertices, skin.faces, SKIN)] if skin is not None else []) + \
             [(m.vertices, m.faces, PART_COLOURS.get(k, np.array([0.5, 0.7, 0.4]))) for k, m in parts.items()]
    # one depth test over all meshes together, so parts hide the skin behind them
    verts = np.vstack([np.asarray(v, float) for v, _, _ in meshes])
    offsets = np.cumsum([0] + [len(v) for v, _, _ in meshes])
    faces = np.vstack([np.asarray(f) + o for (_, f, _), o in zip(meshes, offsets)])
    colours = np.vstack([np.repeat(c[None, :], len(f), axis=0) for _, f, c in meshes])
    part_pts = np.vstack([np.asarray(m.vertices) for m in parts.values()]) if parts else verts
    for ax, (name, basis) in zip(axes, bases.items()):
        lo, hi = _limits(part_pts @ basis[:2].T)
        _draw_colours(ax, verts, faces, basis, colours, lo, hi)
        _finish(ax, np.stack([lo, hi]), name, pad=0.0)
    fig.suptitle(title or "parts on the skin", fontsize=11)
    for label, c in PART_COLOURS.items():
        if label in parts:
            axes[1].plot([], [], "s", color=c, label=label)
    if parts:
        axes[1].legend(loc="upper right", fontsize=8)
    return _png(fig)


def _limits(points2d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A view's extent (mm): the points' box grown by 5 % of its larger side."""
    lo, hi = points2d.min(axis=0), points2d.max(axis=0)
    pad = 0.05 * float((hi - lo).max())
    return lo - pad, hi + pad


def _draw_colours(ax, vertices, faces, basis, colours, lo, hi) -> None:
    """The triangles seen along ``basis``, flat-shaded by their slant, as one image over lo..hi (mm)."""
    p = vertices @ basis.T
    tri = p[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    ok = (normals[:, 2] > 0) & (norm > 0)  # closed, outward-wound meshes: only faces towards the viewer show
    shade = (0.35 + 0.65 * normals[ok, 2] / norm[ok])[:, None] * colours[ok]
    image = raster(p, faces[ok], shade, lo, hi)
    top = lo[1] + image.shape[0] * (hi[0] - lo[0]) / image.shape[1]
    ax.imshow(image, extent=(lo[0], hi[0], lo[1], top), origin="lower", interpolation="antialiased")


def raster(p: np.ndarray, faces: np.ndarray, colours: np.ndarray, lo: np.ndarray, hi: np.ndarray,
           width_px: int = RASTER_WIDTH_PX) -> np.ndarray:
    """(h, w, 4) RGBA image (uint8; transparent where no triangle is; row 0 at ``lo[1]``) of the
    triangles ``faces`` over the points ``p`` ((n, 3): screen x and y in mm, then depth, larger
    nearer), each filled with its colour ((m, 3), 0..1), over the box lo..hi (mm).

    Painter's algorithm: far to near (stable in depth), each triangle filled by Pillow's polygon
    fill (C; a bare call per triangle, far cheaper than one matplotlib path each); no antialiasing,
    so neighbouring triangles leave no seams.
    """
    from PIL import Image, ImageDraw

    scale = width_px / float(hi[0] - lo[0])
    w, h = int(width_px), max(1, int(math.ceil(float(hi[1] - lo[1]) * scale)))
    xy = (p[:, :2] - lo) * scale
    xy[:, 1] = h - xy[:, 1]  # image rows run downwards
    order = np.argsort(p[faces, 2].mean(axis=1), kind="stable")
    corners = xy[faces[order]].reshape(-1, 6).tolist()
    fills = [(*c, 255) for c in np.clip(np.rint(255 * colours[order]), 0, 255).astype(int).tolist()]
    image = Image.new("RGBA", (w, h), (0, 0, 0, 0))
    draw = ImageDraw.Draw(image)
    polygon = draw.polygon
    for q, c in zip(corners, fills):  # Pillow fills one polygon per call
        polygon(q, fill=c)
    return np.asarray(image)[::-1]


def stress_png(nodes: np.ndarray, bars: np.ndarray, stress_mpa: np.ndarray, axis: np.ndarray, dorsal: np.ndarray,
               yield_mpa: float, loaded: np.ndarray = (), supports: np.ndarray = (), title: str = "") -> bytes:
    """Bars coloured by stress (MPa, colour scale 0 .. yield), two views of the near half each."""
    bases = view_bases(axis, dorsal)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), layout="constrained")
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
    fig.colorbar(sm, ax=list(axes), orientation="horizontal", shrink=0.6, aspect=40,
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
    fig.tight_layout()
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
