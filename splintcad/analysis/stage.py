"""The analysis stage of a build: strength, ventilation, printing, pictures and report.html.

``stage_analysis(state)`` runs after the parts stage (or after the lattice
stages when no parts were made): the load cases on the final lattice with
the limb axis as ``a`` and the split normal (the ``top`` part's side) as
the dorsal direction, holders as rigid links; the ventilation measures; the
print plan of each part; and queues ``preview.png``, ``stress.png``,
``holes.png`` (and ``tradeoff.png`` after a design-by-target search) and
``report.html`` to be written beside the other outputs.
"""

from __future__ import annotations

import gc
from pathlib import Path

import numpy as np
import trimesh

from ..io import atomic_write
from ..lattice.measure import measure
from . import pictures
from .frame import Material
from .html import report_html
from .loads import LoadSettings, analyse_strength
from .printing import Bed, orient, print_plan
from .ventilation import ventilation


def holder_links(lattice, splint, node_radius_mm: float) -> tuple[np.ndarray, ...]:
    """Per holder, the lattice nodes it holds rigidly.

    The nodes inside the holder's box (its template's extents in its local
    frame) grown by the node radius; when that holds fewer than two, the
    nearest node on each side of the split plane.
    """
    if splint is None:
        return ()
    v = lattice.vertices
    side = splint.plane.signed_distance(v)
    groups = []
    for h in splint.holders:
        x, y, z = (np.asarray(a, float) for a in h.frame)
        origin = np.asarray(tuple(h.location.position), float)
        local = (v - origin) @ np.stack([x, y, z]).T
        t = h.template
        lo = np.array([t.x_extent_mm[0], t.y_extent_mm[0], t.z_extent_mm[0]]) - node_radius_mm
        hi = np.array([t.x_extent_mm[1], t.y_extent_mm[1], t.z_extent_mm[1]]) + node_radius_mm
        inside = np.flatnonzero(np.all((local >= lo) & (local <= hi), axis=1))
        if len(inside) < 2:
            dist = np.linalg.norm(v - origin, axis=1)
            inside = np.array([int(np.argmin(np.where(side > 0, dist, np.inf))),
                               int(np.argmin(np.where(side <= 0, dist, np.inf)))])
        groups.append(np.unique(inside))
    return tuple(groups)


def part_meshes(splint) -> dict[str, trimesh.Trimesh]:
    """The parts tessellated exactly as their STL files hold them (the same checked meshes, which the
    STL writers reuse; coordinates rounded to float32 as in the file), as meshes."""
    return {p.label: part_trimesh(splint.mesh(p.label)) for p in splint.parts}


def part_trimesh(mesh) -> trimesh.Trimesh:
    """One part's checked mesh (:class:`splintcad.export.PartMesh`) as its STL file holds it, a trimesh."""
    return trimesh.Trimesh(np.asarray(mesh.vertices, np.float32).astype(float), mesh.faces, process=False)


def stage_analysis(state) -> dict:
    """Strength, ventilation and printing facts; pictures and report.html queued for writing."""
    splint = state.splint
    # The objects the build has made so far are left out of the garbage collector's passes while this
    # stage runs: a full pass over them costs 0.2-0.7 s here (the pictures make many objects), and in
    # forked workers it would write to every page they share with this process.
    gc.freeze()
    try:
        # The parts' tessellation runs in worker processes meanwhile (the STL writers reuse it).
        jobs = splint.mesh_jobs() if splint is not None else None
        try:
            return _analyse(state, jobs)
        finally:
            if jobs is not None:
                jobs.close()
    finally:
        gc.unfreeze()


def _analyse(state, jobs) -> dict:
    p = state.params
    lattice = state.lattice
    splint = state.splint
    dorsal = splint.plane.normal if splint is not None else state.axis.v
    links = holder_links(lattice, splint, p.node_radius)
    settings = LoadSettings(design_load_n=p.design_load_n)
    radii = p.bar_radius_mm if getattr(state, "bar_radii", None) is None else state.bar_radii  # rim bars thicker
    strength = analyse_strength(lattice, radii, Material(), settings, state.axis.direction, dorsal, links,
                                keep_going=True)
    vent = ventilation(lattice, p.bar_radius_mm)
    bending = strength.cases.get("bending")
    pngs = {}
    holes = pictures.holes_png(vent.bin_edges_mm, vent.histogram, vent.closed_holes)
    facts = getattr(state, "facts", {}) or {}
    target = facts.get("target")
    tradeoff = pictures.tradeoff_png(target["table"], target.get("chosen"), target["targets"]) \
        if target and target.get("table") else None
    measures = measure(lattice).as_dict()
    meshes, orientations, printing = {}, {}, None
    if splint is not None:
        downs = {"top": -splint.plane.normal, "bottom": splint.plane.normal}
        bed = Bed(p.bed_x_mm, p.bed_y_mm, p.bed_z_mm)
        made = {}
        for name, mesh in jobs.completed():  # a part meshed first is oriented while the others are meshed
            made[name] = part_trimesh(mesh)
            if jobs.running():
                orientations[name] = orient(made[name], downs.get(name), bed)
        splint.adopt_meshes(jobs)
        meshes = {part.label: made[part.label] if part.label in made else part_trimesh(splint.mesh(part.label))
                  for part in splint.parts}
    # The preview's views are drawn in worker processes while the print plan is made here; the stress
    # picture then in one of them while the preview's figure is made here.
    preview = pictures.PreviewJob(state.scan, meshes, state.axis.direction, dorsal,
                                  "parts on the skin" if meshes else "skin")
    try:
        stress = None
        if bending is not None:
            stress = preview.beside(pictures.stress_png, lattice.vertices, strength.frame.bars,
                                    bending.solution.stress_mpa, state.axis.direction, dorsal,
                                    strength.frame.material.yield_mpa, bending.loaded_nodes, bending.support_nodes,
                                    f"bar stress under bending at {p.design_load_n:g} N")
        if splint is not None:
            printing = print_plan(meshes, downs, bed, p.density_g_cm3, p.cost_per_kg, use_slicer=p.slicer == "auto",
                                  orientations=orientations)
        pngs["preview.png"] = preview.png()
        if stress is not None:
            pngs["stress.png"] = stress()
    finally:
        preview.close()
    pngs["holes.png"] = holes
    if tradeoff is not None:
        pngs["tradeoff.png"] = tradeoff
    sections = {"parameters": p.as_dict(), "landmarks": _landmarks(facts), "measures": measures,
                "strength": strength.as_dict(), "ventilation": vent.as_dict(), "printing": printing,
                "target": target}
    page = report_html(f"splintcad report: {Path(state.source).name}", sections, pngs)
    for name, data in pngs.items():
        state.pending[name] = lambda path, data=data: atomic_write(path, data)
    state.pending["report.html"] = lambda path: atomic_write(path, page.encode())
    out = {"strength": strength.as_dict(), "ventilation": vent.as_dict(), "printing": printing,
           "summary": _summary(strength, vent, printing)}
    return out


def _landmarks(facts: dict) -> dict | None:
    """The landmarks some stage reported (a ``landmarks`` entry in its facts), if any."""
    for stage_facts in facts.values():
        if isinstance(stage_facts, dict) and isinstance(stage_facts.get("landmarks"), dict):
            return stage_facts["landmarks"]
    return None


def _summary(strength, vent, printing) -> str:
    parts = []
    b = strength.cases.get("bending")
    if b is not None:
        parts.append(f"bending {b.stiffness:.3g} N/mm, first yield {b.yield_load:.0f} N (SF {b.safety_factor:.2f})")
    if "squeeze" in strength.cases:
        parts.append(f"squeeze {strength.cases['squeeze'].stiffness:.3g} N/mm")
    parts += [f"{name} not analysed" for name in strength.failed]
    line = "; ".join(parts + [f"open area {100 * vent.open_area_fraction:.1f} %"])
    if printing:
        t = printing["total"]
        line += f"; print {t['time']}, {t['mass_g']:.0f} g, cost {t['cost']:.2f}" + \
                (" (estimate)" if printing["estimate"] else "")
    return line
