"""The finished two-part splint: :func:`make_splint` and its :class:`Splint` result.

``make_splint(lattice, axis, skin, params)`` runs, in order: the lattice solid
(:func:`splintcad.brep.solid.build_solid`, unless a ready one is passed), the split
plane and holder placement (:mod:`splintcad.parts.holders`), the fuse of the holders,
the re-cut of their holes and the split into ``top`` and ``bottom``
(:mod:`splintcad.parts.split`), and the checks the issue asks for: each part one
valid closed solid, the halves' holes coaxial, the volumes adding up.

Viewing the parts::

    from ocp_vscode import show
    show(*splint.parts)                      # build123d Parts, labelled
    # CQ-editor:
    for p in splint.parts:
        show_object(cq.Shape.cast(p.wrapped), name=p.label)
    # or one assembly:
    show_object(splint.to_cadquery())

All lengths mm, volumes mm^3, masses g.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from OCP.TopAbs import TopAbs_FACE

from ..brep.occ import compound, from_binary, from_brep, subshapes, to_binary, to_brep
from ..brep.solid import build_solid
from ..brep.workers import default_workers, fork_pool, worker_pool
from ..errors import StageError
from ..export import PartMeshJobs, export_step, part_mesh, weight_g, write_3mf, write_stl
from ..lattice.lattice import Lattice
from ..mesh.axis import LimbAxis
from ..params import DesignParams
from ..progress import track
from ..templates import TEMPLATES, place
from .holders import (
    Placement,
    SplitPlane,
    conform,
    MIN_EMBED_FRACTION,
    embedding,
    fit_holder,
    reaches_cutter,
    place_holders,
    split_lines,
    split_plane,
)
from .local_split import LocalSplitError, split_local
from .skin import OFFSET_TOLERANCE_MM, SkinDistance, lattice_clearance, lift_lattice
from .split import (
    COAXIAL_TOL_MM,
    VOLUME_REL_ERROR,
    FaceBoxes,
    coaxiality,
    common_volume,
    fuse_holders,
    hole_radii,
    is_valid,
    solids_of,
    separation,
    split,
    volume_and_centre,
)

PART_NAMES = ("top", "bottom")
#: Times a holder named by a failed local split is moved on along its line before the whole-solid booleans.
MAX_HOLDER_MOVES = 2
#: A conformal holder's underside may come this much (mm) closer to the skin than
#: ``holder_clearance_mm`` (the fitted surface between its grid points, the tessellation).
HOLDER_FIT_TOLERANCE_MM = 0.1


@dataclass(frozen=True, eq=False)
class Splint:
    """A splint split into two printable parts.

    Attributes:
        parts: ``(top, bottom)`` build123d Parts, labelled ``"top"`` and
            ``"bottom"``; ``top`` is on the side the split normal points to.
        holders: the placed holders (``splintcad.templates.PlacedHolder``),
            world frame, in the order of ``placements``.
        placements: where each holder went and what its checks measured.
        plane: the split plane.
        report: JSON-ready facts (volumes, weights, holder positions, checks).
        params: the design parameters used.
    """

    parts: tuple[Any, Any]
    holders: tuple[Any, ...]
    placements: tuple[Placement, ...]
    plane: SplitPlane
    report: dict
    params: DesignParams = field(default_factory=DesignParams)
    _meshes: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def top(self) -> Any:
        return self.parts[0]

    @property
    def bottom(self) -> Any:
        return self.parts[1]

    def part(self, name: str) -> Any:
        """The part labelled ``name`` (``"top"`` or ``"bottom"``)."""
        for p in self.parts:
            if p.label == name:
                return p
        raise KeyError(f"no part {name!r}; parts are {[p.label for p in self.parts]}")

    def moved(self, offset_mm) -> Splint:
        """This splint translated by ``offset_mm`` (3,) mm: its parts (labels and colours kept), holders,
        placements and plane. The meshes already made move with the parts
        (:meth:`splintcad.export.PartMesh.moved`), the others are made when asked for; the report
        keeps the positions it was computed at."""
        from build123d import Location

        offset = tuple(float(c) for c in offset_mm)
        parts = tuple(p.moved(Location(offset)) for p in self.parts)  # build123d's copy keeps label and colour
        shift = np.asarray(offset)
        meshes = {key: m for key, m in ((k, m.moved(offset)) for k, m in self._meshes.items()) if m is not None}
        return replace(self, parts=parts, holders=tuple(h.moved(offset) for h in self.holders),
                       placements=tuple(replace(pl, origin=pl.origin + shift) for pl in self.placements),
                       plane=replace(self.plane, point=self.plane.point + shift), _meshes=meshes)

    def to_cadquery(self):
        """A ``cq.Assembly`` named ``splint`` with children ``top`` and ``bottom``."""
        import cadquery as cq

        assembly = cq.Assembly(name="splint")
        colours = {"top": cq.Color(0.85, 0.55, 0.2), "bottom": cq.Color(0.3, 0.55, 0.85)}
        for p in self.parts:
            assembly.add(cq.Shape.cast(p.wrapped), name=p.label, color=colours.get(p.label))
        return assembly

    def workplanes(self) -> dict[str, Any]:
        """``{label: cq.Workplane}`` per part, for CadQuery code that wants Workplanes."""
        import cadquery as cq

        return {p.label: cq.Workplane("XY").add(cq.Shape.cast(p.wrapped)) for p in self.parts}

    def mesh(self, name: str, deflection_mm: float | None = None):
        """The checked closed 2-manifold mesh of one part (:class:`splintcad.export.PartMesh`), made once
        per deflection (``params.stl_deflection_mm`` by default) and shared by its STL and the 3MF."""
        deflection = self.params.stl_deflection_mm if deflection_mm is None else float(deflection_mm)
        key = (name, deflection)
        if key not in self._meshes:
            self._meshes[key] = part_mesh(self.part(name), deflection, name=f"{name}.stl",
                                          brep_volume_mm3=self.report["parts"][name]["volume_mm3"])
        return self._meshes[key]

    def mesh_jobs(self, deflection_mm: float | None = None) -> PartMeshJobs:
        """Start meshing the parts :meth:`mesh` has not made yet side by side in worker processes; hand
        the jobs to :meth:`adopt_meshes` once the caller has done its other work."""
        deflection = self.params.stl_deflection_mm if deflection_mm is None else float(deflection_mm)
        todo = {p.label: p for p in self.parts if (p.label, deflection) not in self._meshes}
        return PartMeshJobs(todo, deflection, volumes={n: self.report["parts"][n]["volume_mm3"] for n in todo},
                            labels={n: f"{n}.stl" for n in todo})

    def adopt_meshes(self, jobs: PartMeshJobs, deflection_mm: float | None = None) -> None:
        """Wait for :meth:`mesh_jobs`' meshes and keep them as :meth:`mesh`'s."""
        deflection = self.params.stl_deflection_mm if deflection_mm is None else float(deflection_mm)
        for name, mesh in jobs.result().items():
            self._meshes[(name, deflection)] = mesh

    def mesh_facts(self, deflection_mm: float | None = None) -> dict:
        """``{part: PartMesh.facts()}``: triangle count, worst chordal deviation, repairs."""
        return {p.label: self.mesh(p.label, deflection_mm).facts() for p in self.parts}

    def export(self, outdir: str | os.PathLike, deflection_mm: float | None = None) -> dict[str, Path]:
        """Write ``splint.step`` (assembly ``splint`` of ``top`` and ``bottom``), ``splint.3mf``,
        ``top.stl`` and ``bottom.stl``.

        Each file is written atomically (complete or absent) and checked by
        :mod:`splintcad.export`. ``deflection_mm`` defaults to
        ``params.stl_deflection_mm``. Returns ``{file name: path}``.
        """
        outdir = Path(outdir)
        out = {"splint.step": self.export_step(outdir / "splint.step"),
               "splint.3mf": self.export_3mf(outdir / "splint.3mf", deflection_mm)}
        for p in self.parts:
            out[f"{p.label}.stl"] = self.export_stl(p.label, outdir / f"{p.label}.stl", deflection_mm)
        return out

    def export_step(self, path: str | os.PathLike) -> Path:
        """Write the STEP assembly ``splint`` of ``top`` and ``bottom`` (mm, coloured) atomically."""
        return export_step({p.label: p for p in self.parts}, path, label="splint")

    def export_stl(self, name: str, path: str | os.PathLike, deflection_mm: float | None = None) -> Path:
        """Write one part's STL (absolute deflection, closed 2-manifold) atomically."""
        return write_stl(self.mesh(name, deflection_mm), path)

    def export_3mf(self, path: str | os.PathLike, deflection_mm: float | None = None) -> Path:
        """Write ``top`` and ``bottom`` as one 3MF (mm, named and coloured objects) atomically."""
        meshes = {p.label: self.mesh(p.label, deflection_mm) for p in self.parts}
        return write_3mf({k: (m.vertices, m.faces) for k, m in meshes.items()}, path)


# --------------------------------------------------------------------------- building


def holder_templates(params: DesignParams, bar_radius_mm: float, **holder_kwargs: Any) -> dict[int, Any]:
    """The holder template per countersink side, ``{+1: Holder, -1: Holder}``.

    For the screw block the head (countersink) goes on the ``top`` part on both
    split lines; as local +Y is +normal on one line and -normal on the other,
    that takes the two mirror variants. Other templates are the same for both.
    """
    if params.holder not in TEMPLATES:
        raise ValueError(f"holder must be one of {sorted(TEMPLATES)}, got {params.holder!r}")
    build = TEMPLATES[params.holder]
    common = {"bar_radius_mm": bar_radius_mm, "node_radius_mm": params.node_radius, **holder_kwargs}
    if params.holder == "screw_block":
        common.setdefault("size", params.screw_size)
    if params.holder == "screw_block" and "countersink_side" not in holder_kwargs:
        one = build(countersink_side=+1, **common)
        return {+1: one, -1: mirrored(one)}
    one = build(**common)
    return {+1: one, -1: one}


def mirrored(holder: Any) -> Any:
    """A template mirrored in its local plane y = 0 (the split plane): the screw block with its
    countersink and nut trap swapped over, without building it again. Hole axes stay lines along
    the same direction (a Y axis keeps pointing along +Y)."""
    import build123d as bd

    def flip(part):
        if part is None:
            return None
        out = type(part)(part.mirror(bd.Plane.XZ).wrapped)
        out.label = part.label
        return out

    def axis(a):
        (x, y, z), (dx, dy, dz) = a
        return (x, 0.0 - y, z), (dx, dy, dz)

    y0, y1 = holder.y_extent_mm
    return replace(holder, part=flip(holder.part), cutter=flip(holder.cutter),
                   loose_parts=tuple(flip(p) for p in holder.loose_parts),
                   hole_axes=tuple(axis(a) for a in holder.hole_axes), y_extent_mm=(-y1, -y0))


def _y_sign(p: Placement, plane: SplitPlane) -> int:
    """+1 when the holder's local +Y (= Z x X) is the split normal, -1 when opposite."""
    return 1 if float(np.cross(p.z_axis, p.x_axis) @ plane.normal) > 0 else -1


class _Placer:
    """The holders' placement of one build: the split plane, the templates, the raw evenly spaced
    placements and what :meth:`place_one` needs to slide one along its line and fit it to the skin."""

    def __init__(self, lattice: Lattice, axis: LimbAxis, skin: trimesh.Trimesh | None, params: DesignParams,
                 bars: Any, holder_t_window: tuple[float, float] | None, holder_kwargs: dict | None):
        self.axis, self.params, self.bars, self.window = axis, params, bars, holder_t_window
        self.plane = split_plane(axis, params.split_angle_deg)
        self.templates = holder_templates(params, lattice.bar_radius_mm, **(holder_kwargs or {}))
        self.length = max(h.x_extent_mm[1] - h.x_extent_mm[0] for h in self.templates.values())
        self.raw = place_holders(lattice, axis, self.plane, per_side=params.holders_per_side,
                                 holder_length_mm=self.length, t_window=holder_t_window)
        self.surface = lattice.support.mesh
        self.lines = {ln.side: ln for ln in split_lines(self.surface, axis, self.plane)}
        self.sd = SkinDistance.of(skin, bars.nodes) if skin is not None else None
        self.blocks: dict = {}  # each template fused with its skin-side block, once (see holders.conform)

    def template_for(self, p: Placement):
        """The countersink variant whose head side (+Y or -Y) is the top part's side."""
        return self.templates[_y_sign(p, self.plane)]

    def fitted(self, p: Placement):
        """The holder placed at ``p`` and fitted to the skin, or None when no bar reaches into it."""
        h = place(self.template_for(p), p.origin, p.x_axis, p.z_axis)
        if self.sd is None:
            return h, {}
        bars = self.bars
        part, facts = conform(h, p, self.sd, self.params.holder_clearance_mm, blocks=self.blocks)
        fit = facts.pop("fit")
        depth = embedding(p, h.template, fit, bars.nodes, bars.edges, bars.bar_radius)
        if depth < MIN_EMBED_FRACTION * float(np.min(bars.bar_radius)):
            return None  # its underside is fitted above the bars here: slide on
        facts["bar_embedding_mm"] = round(depth, 4)
        return replace(h, part=part), facts

    def place_one(self, p: Placement, avoid: tuple[float, ...] = ()) -> tuple[Placement, Any, dict]:
        """The holder slid from ``p`` to the nearest spot that takes in a bar (not within 0.5 mm of ``avoid``)."""
        def accept(q: Placement):
            return None if any(abs(q.t_mm - a) < 0.5 for a in avoid) else self.fitted(q)

        q, (h, facts) = fit_holder(p, self.template_for(p), self.lines[p.side], self.surface, self.axis, self.plane,
                                   self.bars.nodes, self.bars.edges, 0.5 * self.length,
                                   per_side=self.params.holders_per_side, t_window=self.window, accept=accept)
        if facts:
            q = replace(q, skin_clearance_mm=facts.pop("measured_skin_clearance_mm"))
        return q, h, facts


_EARLY: Any = None  # the _Placer of the HolderJob being started (inherited by its forked process)


def _early_job() -> list:
    """Every holder of the started :class:`HolderJob` placed and fitted, in order (in its forked process):
    :func:`_placed_out` tuples, or ("error", message) at the first :class:`StageError`."""
    placer = _EARLY
    out = []
    for p in placer.raw:
        try:
            out.append(_placed_out(*placer.place_one(p)))
        except StageError as exc:
            return out + [("error", exc.problem)]
    return out


class HolderJob:
    """The holders placed and fitted to the skin in a forked process while the lattice solid is built.

    The placement needs the lattice, its bars (:func:`splintcad.brep.bars.prepare_bars`, the
    :class:`~splintcad.brep.bars.BarSet` the solid is then built from) and the skin, not the solid,
    so it can run beside the solid's own workers; :func:`make_splint` (``holders=``) takes its
    holders, which are those it would place itself (each comes back as binary BRep on either
    way). Not started (``outs()`` is None, the holders are placed in :func:`make_splint`) with one
    worker process (``$SPLINTCAD_WORKERS=1``), without ``fork``, without a skin or without holders.
    """

    def __init__(self, lattice: Lattice, axis: LimbAxis, skin: trimesh.Trimesh | None, params: DesignParams,
                 bars: Any, holder_t_window: tuple[float, float] | None = None, holder_kwargs: dict | None = None):
        global _EARLY
        self._inputs = (lattice, skin, params, bars, holder_t_window, dict(holder_kwargs or {}))
        self.placer = _Placer(lattice, axis, skin, params, bars, holder_t_window, holder_kwargs)
        self._pool = self._future = None
        if (default_workers() > 1 and "fork" in multiprocessing.get_all_start_methods()
                and self.placer.sd is not None and self.placer.raw):
            _EARLY = self.placer
            try:
                self._pool = fork_pool(1)
                self._future = self._pool.submit(_early_job)  # forks now: the process has the placer
            finally:
                _EARLY = None

    def serves(self, lattice: Lattice, skin: Any, params: DesignParams, bars: Any,
               holder_t_window: Any, holder_kwargs: dict | None) -> bool:
        """Whether it was started on these inputs (the same objects, equal parameters)."""
        mine = self._inputs
        return (mine[0] is lattice and mine[1] is skin and mine[2] == params and mine[3] is bars
                and mine[4] == holder_t_window and mine[5] == dict(holder_kwargs or {}))

    def outs(self) -> list | None:
        """The placed holders (:func:`_placed_out` tuples), waiting for them; None when not started."""
        if self._future is None:
            return None
        try:
            return self._future.result()
        finally:
            self.close()

    def close(self) -> None:
        """End its process: ended at once while it still works (its holders are not wanted, or the
        build stops), else told to exit once its result is in (without waiting for it to be gone)."""
        if self._pool is None:
            return
        if self._future is not None and not self._future.done():
            self._pool.terminate()
        else:
            self._pool.shutdown(wait=False)
        self._pool = None


def make_splint(
    lattice: Lattice,
    axis: LimbAxis,
    skin: trimesh.Trimesh | None,
    params: DesignParams | None = None,
    *,
    solid: Any = None,
    holder_kwargs: dict | None = None,
    check_intersection: bool = False,
    holder_t_window: tuple[float, float] | None = None,
    holders: "HolderJob | None" = None,
) -> Splint:
    """Build the two-part splint of a lattice.

    Args:
        lattice: the final lattice (its ``surface``, if any, is where holders sit).
        axis: the limb axis (sets the split plane and the holders' spacing).
        skin: the closed skin scan (mm) the holders must stay outside; ``None``
            skips that check (reported as ``skin_checked: false``).
        params: design parameters: ``split_angle_deg``, ``split_gap_mm``,
            ``holders_per_side``, ``holder``, ``node_radius``, ``density_g_cm3``.
        solid: a ready :class:`splintcad.brep.solid.SolidResult` of this lattice (its
            nodes already lifted off the skin, see :func:`splintcad.parts.skin.lift_lattice`),
            to skip :func:`build_solid`. Without it the lattice is lifted and built here.
        holder_kwargs: extra template parameters (e.g. ``{"width_mm": 18}``).
        check_intersection: also compute the common volume of the two parts by a
            boolean (seconds). Without it the parts are proved apart by their exact
            distances from the split plane (each at least half the gap on its
            side), which is what makes their common volume 0.
        holder_t_window: (min, max) axial coordinates (mm from ``axis.origin``)
            the holders keep to (sliding too); default the whole split line.
        holders: a :class:`HolderJob` started on the same lattice, skin, parameters and bars
            (``solid.bars``) before the solid was built: its holders are taken (the same ones
            this would place); one for other inputs is closed and the holders placed here.

    Raises:
        StageError: the bars or nodes come closer to the skin than ``clearance_mm
            - 0.3`` or a holder closer than ``holder_clearance_mm - 0.1``, a split
            line has no bars under a holder, the fuse
            does not give one solid, a part is not one valid solid, or the holes
            are not coaxial within 0.05 mm.
    """

    params = params or DesignParams()
    times: dict[str, float] = {}
    t = time.perf_counter()
    if solid is None:
        if skin is not None:
            lattice, _lift = lift_lattice(lattice, skin, lattice.bar_radius_mm, params.node_radius,
                                          params.clearance_mm)
        solid = build_solid(lattice, node_radius_mm=params.node_radius)
    times["solid"] = time.perf_counter() - t

    t = time.perf_counter()
    early = holders.outs() if holders is not None and holders.serves(lattice, skin, params, solid.bars,
                                                                         holder_t_window, holder_kwargs) else None
    if early is None:
        if holders is not None:
            holders.close()
        placer = _Placer(lattice, axis, skin, params, solid.bars, holder_t_window, holder_kwargs)
        outs = _place_all(placer.place_one, placer.raw, placer.template_for,
                          placer.sd is not None and len(placer.raw) > 1, solid.bars)
    else:
        placer = holders.placer
        outs = (_placed_in(out, placer.template_for) for out in early)
    plane, raw, place_one, bars, sd = placer.plane, placer.raw, placer.place_one, placer.bars, placer.sd
    placements, placed, conform_facts = [], [], []
    for q, h, facts in track(outs, "holders", total=len(raw)):
        placements.append(q)
        placed.append(h)
        conform_facts.append(facts)
    times["place"] = time.perf_counter() - t

    t = time.perf_counter()
    moved: list[str] = []
    tried: dict[int, list[float]] = {}
    for attempt in range(MAX_HOLDER_MOVES + 1):
        # Holes are re-cut only where a bar or node may reach into them (else the fuse left them open).
        recut = [h.cutter.wrapped if h.cutter is not None and reaches_cutter(p, h.template, bars) else None
                 for h, p in zip(placed, placements)]
        try:
            cut = _split_parts(solid, placed, placements, recut, plane, params, local=params.split_gap_mm > 0)
        except LocalSplitError as exc:
            if exc.holders and attempt < MAX_HOLDER_MOVES:
                # A holder meets a bar in a tangency the fuse cannot resolve: move it on along its line.
                for k in exc.holders:
                    tried.setdefault(k, []).append(placements[k].t_mm)
                    placements[k], placed[k], conform_facts[k] = place_one(raw[k], avoid=tuple(tried[k]))
                    moved.append(placements[k].name)
                continue
            cut = _split_parts(solid, placed, placements, recut, plane, params, local=False)
            cut["local_error"] = str(exc)
        break
    cut["moved_holders"] = moved
    times.update(cut.pop("seconds"))
    times["split"] = time.perf_counter() - t

    t = time.perf_counter()
    parts = []
    part_facts = {}
    for name in PART_NAMES:
        shape = cut[name]
        part = as_part(shape, name)
        n = len(solids_of(shape))
        if not cut["valid"][name] or n != 1:
            raise StageError(f"part {name}: valid={cut['valid'][name]}, {n} solids (need one valid solid)")
        vol = cut["volumes"][name]
        part_facts[name] = {"volume_mm3": round(vol, 3), "weight_g": round(weight_g(vol, params.density_g_cm3), 3),
                            "valid": True, "solids": n, "closed": cut["closed"][name],
                            "faces": len(subshapes(shape, TopAbs_FACE)),
                            "dropped_fragments_mm3": [round(v, 4) for v in cut["dropped"][name]]}
        parts.append(part)
    holder_facts = []
    worst = 0.0
    # Boxes made once for all the holes (after a local split by its jobs, with its faces).
    near = {k: FaceBoxes(cut["near"][k]) if cut["method"] != "local" else FaceBoxes.of(*cut["near"][k])
            for k in PART_NAMES}
    for p, h, fitted in zip(placements, placed, conform_facts):
        facts = {**p.as_dict(), **fitted}
        facts["template"] = h.name
        facts["hole_axes"] = [{"point": list(a), "direction": list(d)} for a, d in h.hole_axes]
        radii = hole_radii(h.template)
        if h.template.straddles_split and h.hole_axes and radii:
            co = coaxiality(near["top"], near["bottom"], h.hole_axes[0], radii)
            facts["coaxiality"] = co
            if min(co["found_top"], co["found_bottom"]) == 0:
                raise StageError(f"{p.name}: a half lost its hole (found top {co['found_top']}, "
                                 f"bottom {co['found_bottom']})")
            worst = max(worst, co["max_offset_mm"], co["between_halves_offset_mm"])
        holder_facts.append(facts)
    if worst > COAXIAL_TOL_MM:
        raise StageError(f"holder holes are {worst:.3f} mm off coaxial (tolerance {COAXIAL_TOL_MM} mm)")
    top_v, bot_v = cut["volumes"]["top"], cut["volumes"]["bottom"]
    dropped = sum(sum(v) for v in cut["dropped"].values())
    # No common volume: each part lies wholly on its side of the gap (exact distances from the plane;
    # after a local split, of the faces it made: the others lie beyond the gap by their boxes).
    apart = dict(cut["apart"]) if cut["method"] == "local" else {k: separation(cut["near"][k], plane)
                                                                 for k in PART_NAMES}
    half_gap = 0.5 * params.split_gap_mm
    if apart["top"] < half_gap - 1e-6 or apart["bottom"] > -half_gap + 1e-6:
        raise StageError(f"the parts reach across the split gap (top {apart['top']:+.4f} mm, bottom "
                         f"{apart['bottom']:+.4f} mm from the plane, gap {params.split_gap_mm} mm)")
    intersection = common_volume(cut["top"], cut["bottom"]) if check_intersection else 0.0
    times["checks"] = time.perf_counter() - t

    clearance = None
    if sd is not None:
        c = lattice_clearance(sd, bars.nodes, bars.edges, bars.bar_radius, bars.node_radius)
        holders_min = min((p.skin_clearance_mm for p in placements), default=float("inf"))
        required = params.clearance_mm - OFFSET_TOLERANCE_MM
        lowest = min(c["bars"], c["nodes"])
        clearance = {"min_mm": round(min(lowest, holders_min), 4), "bars_mm": round(c["bars"], 4),
                     "nodes_mm": round(c["nodes"], 4), "holders_mm": round(holders_min, 4),
                     "required_lattice_mm": round(required, 4),
                     "required_holders_mm": round(params.holder_clearance_mm - HOLDER_FIT_TOLERANCE_MM, 4)}
        if lowest < required - 1e-6:
            raise StageError(f"the lattice comes {lowest:.2f} mm from the skin, closer than clearance_mm - "
                             f"{OFFSET_TOLERANCE_MM} = {required:.2f} mm: lift its nodes (the clearance stage)")
        if holders_min < params.holder_clearance_mm - HOLDER_FIT_TOLERANCE_MM:
            raise StageError(f"a holder comes {holders_min:.2f} mm from the skin, closer than holder_clearance_mm "
                             f"({params.holder_clearance_mm} mm) less {HOLDER_FIT_TOLERANCE_MM} mm")
    report = {
        "plane": plane.as_dict(),
        "gap_mm": params.split_gap_mm,
        "holder": params.holder,
        "holders_per_side": params.holders_per_side,
        "skin_checked": skin is not None,
        "skin_clearance": clearance,
        "parts": part_facts,
        "total_weight_g": round(weight_g(top_v + bot_v, params.density_g_cm3), 3),
        "lattice_volume_mm3": round(solid.volume_mm3, 3),
        "unsplit_volume_mm3": round(cut["unsplit"], 3),
        "gap_volume_mm3": round(cut["gap"], 3),
        "dropped_fragments_volume_mm3": round(dropped, 4),
        # unsplit = top + bottom + gap + dropped, up to OCCT's volume integration error
        "volume_balance_mm3": round(cut["unsplit"] - top_v - bot_v - cut["gap"] - dropped, 4),
        "split_method": cut["method"],
        "split_local_faces": cut.get("local_faces"),
        "split_local_error": cut.get("local_error"),
        "moved_holders": cut["moved_holders"],
        "intersection_volume_mm3": round(intersection, 6),
        "plane_distance_mm": {k: round(v, 5) for k, v in apart.items()},
        "coaxial_max_offset_mm": worst,
        "holders": holder_facts,
        "hardware": list(placed[0].template.hardware) if placed else [],
        "seconds": {k: round(v, 2) for k, v in times.items()},
    }
    return Splint(tuple(parts), tuple(placed), tuple(placements), plane, report, params)  # type: ignore[arg-type]


_PLACE_ONE: Any = None  # the holder placement of the build whose workers are running (inherited by fork)


def _place_job(k: int) -> tuple:
    """One holder placed and fitted in a worker process: (placement, its part as binary BRep, facts),
    or ("error", message) for a :class:`StageError`."""
    try:
        return _placed_out(*_PLACE_ONE(k))
    except StageError as exc:
        return ("error", exc.problem)


def _place_all(place_one, raw: list, template_for, parallel: bool, bars):
    """``place_one(p)`` for each of ``raw``, in order: in the B-rep worker processes when ``parallel``
    and there are several (each holder's fit to the skin is independent of the others').

    Each part comes back through binary BRep (exact doubles), in this process too: then no two
    holders share the template's sub-shapes, whose tolerances the split's fuse may raise, and the
    parts are the same whether placed here or in workers."""
    global _PLACE_ONE
    workers = min(default_workers(), len(raw))
    if not parallel or workers <= 1:
        outs = (_placed_out(*place_one(p)) for p in raw)
        yield from (_placed_in(out, template_for) for out in outs)
        return
    _PLACE_ONE = lambda k: place_one(raw[k])  # noqa: E731 (forked workers inherit it)
    try:
        with worker_pool(bars, workers) as pool:
            for out in pool.map(_place_job, range(len(raw))):
                yield _placed_in(out, template_for)
    finally:
        _PLACE_ONE = None


def _placed_out(q: Placement, h, facts: dict) -> tuple:
    return q, to_binary(h.part.wrapped), facts


def _placed_in(out: tuple, template_for) -> tuple:
    """(placement, placed holder, facts) from :func:`_placed_out`'s tuple (or raise its error)."""
    if out[0] == "error":
        raise StageError(out[1])
    q, data, facts = out
    h = place(template_for(q), q.origin, q.x_axis, q.z_axis)
    part = type(h.part)(from_binary(data))  # a build123d Part, as conform() makes it
    part.label = h.part.label
    return q, replace(h, part=part), facts


def _split_parts(solid: Any, placed: list, placements: list, recut: list, plane: SplitPlane,
                 params: DesignParams, local: bool = True) -> dict:
    """The lattice solid with its holders fused, holes re-cut and split into ``top`` and ``bottom``.

    With ``local``, by one general fuse of the faces near the holders and the gap
    (:func:`splintcad.parts.local_split.split_local`, which raises ``LocalSplitError``
    when a check fails); else by booleans of the whole solid (:func:`fuse_holders`,
    :func:`split`). Returns
    the two shapes, their volumes, validity, closedness, dropped crumbs, the unsplit
    and gap volumes, the faces near the gap per part (``near``: where the checks
    look), the ``method`` used (``"local"`` or ``"whole"``) and the time of each step.
    """
    bars = solid.bars
    holders = [h.part.wrapped for h in placed]
    seconds: dict[str, float] = {}
    if local:
        loc = split_local(solid.part.wrapped, bars, holders, recut, plane, params.split_gap_mm,
                          face_volumes=getattr(solid, "face_volumes", None))
        if loc.unfused:
            names = ", ".join(placements[k].name for k in loc.unfused)
            raise StageError(f"{names}: not fused to the bars (no part of it lies inside them)")
        seconds.update({f"split_{k}": v for k, v in loc.seconds.items()})
        return {"top": loc.top, "bottom": loc.bottom, "volumes": loc.volumes, "unsplit": loc.unsplit_volume_mm3,
                "gap": loc.gap_volume_mm3, "dropped": loc.dropped, "method": "local",
                "local_faces": f"{loc.local_faces} of {loc.lattice_faces}",
                "valid": {"top": True, "bottom": True}, "closed": {"top": True, "bottom": True},
                "near": {k: (v, loc.near_boxes[k]) for k, v in loc.near_faces.items()}, "apart": loc.apart,
                "seconds": seconds}
    t = time.perf_counter()
    fused = fuse_holders(solid.part.wrapped, holders, [c for c in recut if c is not None])
    n_fused = len(solids_of(fused))
    if n_fused != solid.solids:
        raise StageError(f"fusing the holders gave {n_fused} solids, the lattice has {solid.solids}: "
                         f"a holder is not fused to the bars")
    unsplit = volume_and_centre(fused, VOLUME_REL_ERROR)[0]
    seconds["fuse"] = time.perf_counter() - t
    t = time.perf_counter()
    res = split(fused, plane, params.split_gap_mm)
    seconds["split"] = time.perf_counter() - t
    shapes = {"top": res.top, "bottom": res.bottom}
    return {**shapes, "volumes": {k: volume_and_centre(v, VOLUME_REL_ERROR)[0] for k, v in shapes.items()},
            "unsplit": unsplit, "gap": res.gap_volume_mm3, "dropped": res.dropped, "method": "whole",
            "valid": {k: is_valid(v) for k, v in shapes.items()},
            "closed": {k: _closed(v) for k, v in shapes.items()}, "near": shapes, "seconds": seconds}


def _part_from_brep(data: bytes, label: str, colour: tuple | None):
    """Unpickle a :class:`SplintPart` (see its ``__reduce__``)."""
    part = SplintPart(from_brep(data))
    part.label = label
    if colour is not None:
        import build123d as bd

        part.color = bd.Color(*colour)
    return part


def _splint_part_class():
    import build123d as bd

    class SplintPart(bd.Part):
        """A build123d Part that pickles as BRep text (build123d's own pickling of
        these shapes fails in ``BinTools_ShapeSet::ReadGeometry``), so parts can
        cross process boundaries, e.g. from batch workers."""

        def __reduce__(self):
            colour = None if self.color is None else tuple(self.color.to_tuple())
            return (_part_from_brep, (to_brep(self.wrapped), self.label, colour))

    SplintPart.__module__ = __name__
    SplintPart.__qualname__ = "SplintPart"
    return SplintPart


SplintPart = _splint_part_class()


def as_part(shape, label: str):
    """A labelled, picklable build123d Part (:class:`SplintPart`) of one OCCT solid.

    Wrapped in a one-solid compound: build123d 0.10's ``Part`` around a bare
    ``TopoDS_Solid`` reports volume 0 (it sums over a compound's solids).
    """
    part = SplintPart(compound([shape]))
    part.label = label
    return part


def _closed(shape) -> bool:
    """Every shell of the shape is closed (BRep_Tool's IsClosed on each shell)."""
    from OCP.BRep import BRep_Tool
    from OCP.TopAbs import TopAbs_SHELL

    return all(bool(BRep_Tool.IsClosed_s(shell)) for shell in subshapes(shape, TopAbs_SHELL))


def splint_summary(splint: Splint) -> str:
    """One progress line: part weights and holder count."""
    r = splint.report
    return (f"top {r['parts']['top']['weight_g']:.1f} g, bottom {r['parts']['bottom']['weight_g']:.1f} g, "
            f"{len(r['holders'])} {r['holder']} holders, gap {r['gap_mm']:g} mm, "
            f"holes coaxial within {r['coaxial_max_offset_mm']:.1e} mm")

