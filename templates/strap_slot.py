"""Strap slot: a loop on one side of the split for a hook-and-loop strap.

A rectangular frame sits on the lattice next to the split line; its window
runs along Y (around the limb), so a strap that wraps around the splint
passes through it, folds back over the bridge and closes on itself. The base
under the window is fused to the bars; the window floor stays above the
lattice top so no bar or node narrows it. The frame is a prism along Y (the
assumed build direction), with its top edges and the window's strap-bearing
edges chamfered so the strap does not chafe on a sharp corner.
"""

from __future__ import annotations

import build123d as bd

from .holder import (
    LATTICE_MARGIN_MM,
    TOOL_OVERSHOOT_MM,
    Holder,
    base_geometry,
    make_holder,
    require,
    require_non_negative,
    require_positive,
)

#: Chamfer (mm) of the window edges the strap bears on, at most.
_WINDOW_CHAMFER_MM = 0.5


def strap_slot(
    *,
    bar_radius_mm: float = 2.0,
    node_radius_mm: float | None = None,
    depth_below_mm: float | None = None,
    side: int = +1,
    strap_width_mm: float = 25.0,
    strap_thickness_mm: float = 2.5,
    slot_clearance_mm: float = 1.0,
    post_width_mm: float = 4.0,
    bridge_thickness_mm: float = 3.0,
    depth_mm: float = 6.0,
    split_margin_mm: float = 1.0,
    min_wall_mm: float = 1.2,
    chamfer_mm: float = 0.8,
) -> Holder:
    """Build the strap slot in the local frame (see ``splintcad.templates``).

    The frame spans x in +/-(strap_width_mm + slot_clearance_mm)/2 + post_width_mm,
    y from side * split_margin_mm to side * (split_margin_mm + depth_mm), and
    z from -depth_below_mm to the top of the bridge.

    Args:
        bar_radius_mm: lattice bar radius; the frame never goes below z = -bar_radius_mm.
        node_radius_mm: node sphere radius (default 1.25 * bar_radius_mm); the
            window floor is kept above max(bar, node radius).
        depth_below_mm: depth of the underside below the bar-centreline surface
            (default 0.5 * bar_radius_mm), in [0, bar_radius_mm].
        side: +1 or -1, the side of the split plane (sign of local y) it sits on.
        strap_width_mm: strap width (hook-and-loop: 20-25 mm usual).
        strap_thickness_mm: strap thickness (hook and loop pressed together ~2.5 mm).
        slot_clearance_mm: added to the strap width and thickness for the window.
        post_width_mm: width (X) of each post beside the window.
        bridge_thickness_mm: thickness (Z) of the bar over the window.
        depth_mm: extent along Y (how wide a band of the strap it guides).
        split_margin_mm: distance from the split plane to the frame, so the
            split (and its gap) never touches it.
        min_wall_mm: thinnest post or bridge allowed.
        chamfer_mm: chamfer of the top edges (0 for none).

    Returns:
        A :class:`Holder` with ``straddles_split=False``, ``side=side`` and no hole axes.

    Raises:
        ValueError: naming the parameter, for a value out of range or a post or
            bridge thinner than min_wall_mm.
    """
    base = base_geometry(bar_radius_mm, node_radius_mm, depth_below_mm)
    require(side in (1, -1), "side", f"must be +1 or -1, got {side!r}")
    require_positive(
        strap_width_mm=strap_width_mm, strap_thickness_mm=strap_thickness_mm,
        post_width_mm=post_width_mm, bridge_thickness_mm=bridge_thickness_mm,
        depth_mm=depth_mm, min_wall_mm=min_wall_mm,
    )
    require_non_negative(slot_clearance_mm=slot_clearance_mm, split_margin_mm=split_margin_mm,
                         chamfer_mm=chamfer_mm)
    for name, value in (("post_width_mm", post_width_mm), ("bridge_thickness_mm", bridge_thickness_mm),
                        ("depth_mm", depth_mm)):
        require(value >= min_wall_mm, name, f"{value} mm is thinner than min_wall_mm={min_wall_mm} mm")
    require(chamfer_mm < 0.5 * min(post_width_mm, bridge_thickness_mm, depth_mm), "chamfer_mm",
            f"{chamfer_mm} mm must be under half the post width, bridge thickness and depth")

    window_w = strap_width_mm + slot_clearance_mm
    window_h = strap_thickness_mm + slot_clearance_mm
    floor_z = base.lattice_top_z + LATTICE_MARGIN_MM
    top_z = floor_z + window_h + bridge_thickness_mm
    length = window_w + 2 * post_width_mm
    y_mid = side * (split_margin_mm + depth_mm / 2)

    body = bd.Pos(0, y_mid, (base.underside_z + top_z) / 2) * bd.Box(length, depth_mm, top_z - base.underside_z)
    if chamfer_mm > 0:
        body = bd.chamfer([e for e in body.edges() if abs(e.center().Z - top_z) < 1e-6], chamfer_mm)
    window = bd.Pos(0, y_mid, floor_z + window_h / 2) * bd.Box(
        window_w, depth_mm + 2 * TOOL_OVERSHOOT_MM, window_h)
    part = body - window
    part = _chamfer_window(part, window_w, floor_z, window_h, min(_WINDOW_CHAMFER_MM, window_h / 4))
    return make_holder(
        "strap_slot", part, hole_axes=[], straddles_split=False, side=side, cutter=window,
        hardware=[f"hook-and-loop strap, {strap_width_mm:g} mm wide"],
    )


def _chamfer_window(part: bd.Part, window_w: float, floor_z: float, window_h: float, size: float) -> bd.Part:
    """Chamfer the four window edges along X, where the strap bends round the frame."""
    if size <= 0:
        return part
    edges = [
        e for e in part.edges()
        if abs(e.center().X) < window_w / 2 - 1e-6  # inside the window's width: runs along X
        and min(abs(e.center().Z - floor_z), abs(e.center().Z - floor_z - window_h)) < 1e-6
    ]
    return bd.chamfer(edges, size)
