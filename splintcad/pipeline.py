"""The build pipeline: a sequence of named stages over one :class:`BuildState`.

Each stage is a function ``stage(state) -> dict`` that reads what earlier
stages left in the state, stores its own result there, and returns the facts
it wants in ``report.json``. :func:`build` times every stage, prints a progress
line per stage, and writes the outputs atomically. Later stages plug in by
appending to :data:`STAGES`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from . import __version__
from .analysis.stage import stage_analysis
from .analysis.target import stage_target
from .brep.bars import prepare_bars
from .brep.solid import SolidResult, build_solid
from .export import export_step, export_stl, weight_g
from .errors import BudgetError, InputError, Interrupted, OutOfTime, SplintError, StageError
from .fingerprint import input_hash
from .guard import build_guard, checkpoint
from .io import OutputFolder, atomic_write, check_mesh_file, jsonable, to_json
from .lattice.lattice import Lattice, write_lattice
from .lattice.measure import measure
from .lattice.optimize import optimize
from .lattice.rim import rim_band
from .mesh.axis import LimbAxis, Profile, limb_axis, profile
from .mesh.offset import offset_surface, skin_rims
from .mesh.remesh import remesh
from .mesh.landmarks import Landmarks, find_landmarks
from .mesh.scan import LIMB_LENGTH_RANGE_MM, ScanRepair, load_scan, prepare_scan
from .mesh.trim import RegionPlan, plan_limb_region, region_planes, thumb_gap_mm, trim
from .params import DesignParams
from .parts.skin import clear_lattice
from .parts.splint import HolderJob, Splint, make_splint, splint_summary
from .progress import report as report_progress
from .synthetic import example

EXAMPLE = "example"  # the source name of the built-in synthetic forearm with hand


@dataclass
class BuildState:
    """Internal: what the stages have made so far (each stage fills its fields).

    Users get a :class:`BuildResult` from :func:`build`; the state is for the
    stages, benchmarks and tests that run a few stages with :func:`run_stages`.
    """

    source: str
    params: DesignParams
    outdir: Path | None = None
    scan: trimesh.Trimesh | None = None
    repair: ScanRepair | None = None
    axis: LimbAxis | None = None
    profile: Profile | None = None
    landmarks: Landmarks | None = None
    region: RegionPlan | None = None
    offset: trimesh.Trimesh | None = None
    patch: trimesh.Trimesh | None = None
    draft: Lattice | None = None
    lattice: Lattice | None = None
    solid: SolidResult | None = None
    splint: Splint | None = None
    rims: tuple = ()  # the scan's open rims (mesh.offset.skin_rims), kept clear by the trim
    bar_radii: np.ndarray | None = None  # per lattice edge (rim bars thicker), mm
    node_radii: np.ndarray | None = None  # per lattice vertex, mm
    holders_job: HolderJob | None = None  # the holders placed while the solid is built (stage_splint takes them)
    # The facts of the stages run so far, by stage name (what goes into report.json).
    facts: dict[str, Any] = field(default_factory=dict)
    # Files to write once every stage has succeeded: name -> writer(path).
    pending: dict[str, Callable[[Path], object]] = field(default_factory=dict)
    outputs: dict[str, str] = field(default_factory=dict)
    stage: str = ""  # the stage running now (for the time budget's message)
    report: dict[str, Any] = field(default_factory=dict)  # report.json as written


Stage = tuple[str, Callable[[BuildState], dict]]


@dataclass(frozen=True, eq=False)
class BuildResult:
    """What :func:`build` made and where it wrote it. Lengths in mm.

    Attributes:
        source: the scan file, or ``"example"`` for the built-in synthetic forearm with hand.
        outdir: the output folder.
        params: the design parameters used.
        scan: the repaired scan (trimesh, mm), with ``repair`` saying what was mended.
        axis: the limb axis (distal -> proximal).
        draft: the remeshed lattice before optimisation.
        lattice: the final lattice (its edges are the bars).
        solid: the checked B-rep of the whole lattice, or None if the solid stage did not run.
        splint: the two-part splint (build123d parts ``top`` and ``bottom``), or None if
            the parts stage did not run.
        report: the contents of ``report.json``.
        outputs: file name -> path of every file written.
    """

    source: str
    outdir: Path
    params: DesignParams
    scan: trimesh.Trimesh
    repair: ScanRepair
    axis: LimbAxis
    draft: Lattice
    lattice: Lattice
    solid: SolidResult | None
    splint: Splint | None
    report: dict[str, Any]
    outputs: dict[str, Path]


def stage_load(state: BuildState) -> dict:
    if state.source == EXAMPLE:
        state.scan, state.repair = prepare_scan(example(seed=state.params.seed), state.params.units,
                                                source="built-in example",
                                                scale_mm_per_unit=state.params.scale_mm_per_unit)
    else:
        try:
            state.scan, state.repair = load_scan(state.source, state.params.units, state.params.scale_mm_per_unit)
        except SplintError:
            raise
        except ValueError as exc:  # the loader's checks of the file's contents (units, size)
            raise InputError(state.source, str(exc)) from None
    m = state.scan
    _check_limb_size(state)
    return {"repair": state.repair.as_dict(), "vertices": len(m.vertices), "faces": len(m.faces),
            "extent_mm": np.ptp(m.vertices, axis=0).round(3).tolist()}


def _check_limb_size(state: BuildState) -> None:
    """A scan whose size in mm is no limb (wrong ``units``) is refused before the offset."""
    lo, hi = LIMB_LENGTH_RANGE_MM
    extent = float(np.ptp(state.scan.vertices, axis=0).max())
    if not lo <= extent <= hi:
        raise InputError(state.source, f"the scan is {extent:.4g} mm long in units {state.repair.units!r}; a limb "
                                       f"is {lo:g}-{hi:g} mm: give the right units (units = 'auto' infers them)")


def stage_axis(state: BuildState) -> dict:
    state.axis = limb_axis(state.scan)
    state.profile = profile(state.scan, state.axis)
    return {"axis": state.axis.as_dict(), "profile": state.profile.as_dict()}


def stage_region(state: BuildState) -> dict:
    """Landmarks of the scan and the splint kind and region from them (before the heavy stages)."""
    state.landmarks = find_landmarks(state.scan, state.axis)
    # A leg on a foot is cut square to the leg's own axis (a foot-and-ankle scan: to the foot's).
    state.region, state.axis, state.profile = plan_limb_region(state.scan, state.axis, state.profile,
                                                               state.landmarks, state.params, source=state.source)
    return {"landmarks": state.landmarks.as_dict(), "kind": state.region.kind, "reason": state.region.reason,
            "plan": state.region.facts}


def stage_offset(state: BuildState) -> dict:
    planes = region_planes(state.region, state.axis) if state.region is not None else ()
    state.offset, report = offset_surface(state.scan, state.params.offset_mm, planes=planes)
    state.rims = skin_rims(state.scan)
    return report.as_dict()


def stage_trim(state: BuildState) -> dict:
    state.patch, report = trim(state.offset, state.axis, state.profile, state.params, state.region, state.rims)
    return report.as_dict()


#: Largest lattice a build makes: the B-rep and holder stages grow with the node count (a forearm at
#: 13 mm has about 250 nodes, a whole leg about 2,000), so a tiny spacing on a big scan is refused
#: before it runs for many minutes.
MAX_LATTICE_NODES = 8000


def stage_remesh(state: BuildState) -> dict:
    p = state.params
    # An equilateral lattice of side h has about 2 / (sqrt(3) h^2) nodes per unit area.
    expected = 2.0 * float(state.patch.area) / (np.sqrt(3.0) * p.spacing_mm ** 2)
    if expected > MAX_LATTICE_NODES:
        raise InputError(state.source, f"spacing_mm = {p.spacing_mm:g} on this {state.patch.area / 100:.0f} cm2 "
                                       f"patch would make about {expected:.0f} nodes (at most {MAX_LATTICE_NODES}): "
                                       f"give a larger spacing_mm (at least "
                                       f"{np.sqrt(2.0 * state.patch.area / (np.sqrt(3.0) * MAX_LATTICE_NODES)):.1f})")
    state.draft = state.lattice = remesh(state.patch, p.spacing_mm, p.bar_radius_mm)
    return {"measures": measure(state.draft).as_dict()}


def stage_optimize(state: BuildState) -> dict:
    mode = state.params.optimizer
    if mode == "off":
        return {"mode": "off"}
    result = optimize(state.draft, mode=mode)
    state.lattice = result.lattice
    return {"mode": mode, "steps": result.steps, "stop": result.stop_reason,
            "ears_dropped": result.ears_dropped,
            "before": measure(state.draft).as_dict(), "after": measure(state.lattice).as_dict()}


def stage_rim(state: BuildState) -> dict:
    """The rim band: rim nodes on their cut curve, rim bars ``rim_bar_radius`` thick (radii per edge)."""
    p = state.params
    band = rim_band(state.lattice, p.rim_bar_radius, p.node_radius_factor, p.node_radius_mm)
    state.lattice = band.lattice
    state.bar_radii, state.node_radii = band.bar_radii, band.node_radii
    facts = dict(band.facts)
    if state.region is not None and state.region.kind == "wrist":
        facts["thumb_gap_mm"] = round(thumb_gap_mm(band.lattice, band.bar_radii, state.region), 3)
    facts["summary"] = (f"{facts['rim_bars']} rim bars at {p.rim_bar_radius:g} mm, "
                        f"{facts['closed_holes_with_rim_bars']} closed holes with them"
                        + (f", bars {facts['thumb_gap_mm']:.1f} mm clear of the thumb" if "thumb_gap_mm" in facts else ""))
    return facts


def stage_clearance(state: BuildState) -> dict:
    """Nodes lifted off the skin where a bar's chord or a node sphere would come too close to it."""
    p = state.params
    bar_radius = p.bar_radius_mm if state.bar_radii is None else state.bar_radii
    node_radius = p.node_radius if state.node_radii is None else state.node_radii
    done = clear_lattice(state.lattice, state.scan, bar_radius, node_radius, p.clearance_mm)
    state.lattice, state.bar_radii, state.node_radii = done.lattice, done.bar_radii, done.node_radii
    lift, facts = done.lift, dict(done.facts)
    facts["summary"] = (f"{done.flips} bars flipped, {lift.lifted_nodes} nodes lifted (at most {lift.max_lift_mm:.2f} "
                        f"mm): bars and nodes {lift.before_mm:+.2f} -> {lift.after_mm:+.2f} mm from the skin, "
                        f"{facts['closed_holes_after']} closed holes, q_min {facts['q_min_after']:.3f}")
    return facts


def stage_solid(state: BuildState) -> dict:
    p = state.params
    bars = prepare_bars(state.lattice, p.bar_radius_mm if state.bar_radii is None else state.bar_radii,
                        p.node_radius if state.node_radii is None else state.node_radii)
    # The holders need the lattice, its bars and the skin, not the solid: placed beside it (one process).
    state.holders_job = HolderJob(state.lattice, state.axis, state.scan, p, bars, _holder_window(state))
    try:
        state.solid = result = build_solid(bars)
    except BaseException:
        state.holders_job.close()
        raise
    # Writers read the state when called: build() moves it back to the file's frame first.
    state.pending["splint.stl"] = lambda path: export_stl(state.solid.part, path, p.stl_deflection_mm)
    state.pending["splint.step"] = lambda path: export_step(state.solid.part, path)
    weight = weight_g(result.volume_mm3, p.density_g_cm3)
    return {**result.summary(), "weight_g": round(weight, 2),
            "summary": (f"{result.solids} valid solid, {result.volume_mm3 / 1000:.1f} cm3, {weight:.1f} g, "
                        f"{100 * result.volume_error:+.3f} % vs mesh union")}


def _holder_window(state: BuildState) -> tuple[float, float] | None:
    """The axial range the holders keep to: a wrist splint's forearm part (on the palm a flat block
    meets a flaring hand); None (the whole split line) for a sleeve."""
    if state.region is not None and state.region.kind == "wrist":
        return (state.region.wrist_t, state.region.t_proximal_cut)
    return None


def stage_splint(state: BuildState) -> dict:
    """Holders placed on the split plane, splint split into ``top`` and ``bottom``.

    Replaces the single-part ``splint.step``/``splint.stl`` queued by the solid
    stage with the two-part assembly ``splint.step`` and ``top.stl``/``bottom.stl``.
    """
    holders, state.holders_job = state.holders_job, None
    splint = make_splint(state.lattice, state.axis, state.scan, state.params, solid=state.solid,
                         holder_t_window=_holder_window(state), holders=holders)
    state.splint = splint
    state.pending.pop("splint.stl", None)
    # Writers read the state when called: build() moves it back to the file's frame first.
    state.pending["splint.step"] = lambda path: state.splint.export_step(path)
    facts = {**splint.report, "summary": splint_summary(splint)}

    def write_stl(path, name):
        state.splint.export_stl(name, path)
        # The mesh is made when written; its facts join this stage's report, written after.
        facts.setdefault("stl", {})[name] = state.splint.mesh(name).facts()

    for part in splint.parts:
        state.pending[f"{part.label}.stl"] = lambda path, name=part.label: write_stl(path, name)
    state.pending["splint.3mf"] = lambda path: state.splint.export_3mf(path)
    return facts


DRAFT_STAGES: list[Stage] = [
    ("load", stage_load),
    ("axis", stage_axis),
    ("region", stage_region),
    ("offset", stage_offset),
    ("trim", stage_trim),
    ("remesh", stage_remesh),
]
STAGES: list[Stage] = DRAFT_STAGES + [
    ("optimize", stage_optimize),
    ("rim", stage_rim),
    ("clearance", stage_clearance),
    ("solid", stage_solid),
    ("splint", stage_splint),
    ("analysis", stage_analysis),
]


def draft_lattice(source: str | os.PathLike = EXAMPLE, params: DesignParams | None = None) -> Lattice:
    """The remeshed draft lattice of a scan (or of the built-in example), in memory."""
    state, _ = run_stages(BuildState(str(source), params or DesignParams()), DRAFT_STAGES, progress=None)
    return state.draft


def run_stages(state: BuildState, stages: list[Stage],
               progress: Callable[[str], None] | None = print) -> tuple[BuildState, dict]:
    """Run ``stages`` in order on ``state``; return it with the per-stage report."""
    report: dict[str, Any] = {"stages": {}, "timings_s": {}}
    state.facts = report["stages"]
    for i, (name, run) in enumerate(stages):
        report_progress("build", i, len(stages), name)
        state.stage = name
        checkpoint()
        start = time.perf_counter()
        try:
            facts = run(state)
        except SplintError:
            raise
        except Exception as exc:
            if type(exc).__module__.split(".")[0] != "pymeshlab":
                raise
            # MeshLab refuses meshes it cannot process (e.g. "not 2-manifold"): the scan's fault.
            raise StageError(f"stage {name}: MeshLab cannot process the mesh ({' '.join(str(exc).split())}); repair the "
                             f"scan (close its holes, make it one manifold surface) and try again") from exc
        elapsed = time.perf_counter() - start
        report["stages"][name] = facts
        report["timings_s"][name] = round(elapsed, 3)
        if progress:
            progress(f"[{name:>9}] {elapsed:6.2f} s  {_summary(name, state, facts)}")
    if state.holders_job is not None:  # the stages ended before the splint stage took its holders
        state.holders_job.close()
        state.holders_job = None
    report_progress("build", len(stages), len(stages))
    return state, report


def build(source: str | os.PathLike, outdir: str | os.PathLike, params: DesignParams | None = None,
          stages: list[Stage] | None = None,
          progress: Callable[[str], None] | None = print,
          max_seconds: float | None = None) -> BuildResult:
    """Run the whole pipeline on a scan file (or ``"example"``) and write ``outdir``.

    Writes ``lattice.obj`` (the final lattice), ``draft_lattice.obj``, the files
    stages queued in ``state.pending`` (``splint.step``, ``top.stl``, ...),
    ``report.json`` (parameters, inferred units and axis, every stage's facts and
    time) and the manifest ``.complete``. The parameters, the scan file and the
    output folder are checked before any stage runs; every file is made (and
    checked) in a staging folder beside ``outdir`` and published in one step
    (:class:`splintcad.io.OutputFolder`), so ``outdir`` is either untouched or
    one complete build. Files of an older build there that this one does not
    write are removed (and named in the progress line).

    ``max_seconds`` (None: no limit) stops the build with a
    :class:`~splintcad.errors.BudgetError`; SIGINT/SIGTERM/SIGHUP stop it
    cleanly (workers ended, nothing published). Failures caused by the input
    are :class:`~splintcad.errors.SplintError` naming the scan file.
    """
    params = DesignParams() if params is None else params
    if not isinstance(params, DesignParams):
        raise TypeError(f"params must be a DesignParams, got {type(params).__name__}")
    source = str(source)
    if source != EXAMPLE:
        check_mesh_file(source)
    out = OutputFolder(outdir)
    out.check()
    outdir = out.out
    state = BuildState(source, params, outdir)
    label = "built-in example" if source == EXAMPLE else source
    with build_guard(max_seconds):
        try:
            with out:
                stages = stages if stages is not None else STAGES
                if params.has_targets:  # design by target: choose spacing and bar radius first
                    stages = [("target", stage_target), *stages]
                state, report = run_stages(state, stages, progress)
                to_file_frame(state)
                _write_outputs(state, report, out, source, params)
                checkpoint()
                names = out.written()
                stale = out.stale(names)
                out.publish()
        except OutOfTime:
            raise BudgetError(f"the build ran past its time budget of {max_seconds:g} s (max_seconds) in "
                              f"stage {state.stage}; nothing was written: raise the budget",
                              label) from None
        except StageError as exc:
            raise exc.with_path(label) from exc
        except InputError as exc:
            if source == EXAMPLE and str(exc.path) == EXAMPLE:
                raise InputError(label, exc.problem) from None
            raise
        except Interrupted as exc:
            if out.published:  # the signal came during the publish (held until its end): the build is out
                raise Interrupted(exc.signum, f"the build had finished: {outdir} is complete") from None
            raise
    if progress:
        progress(f"wrote {', '.join(names)} to {outdir}"
                 + (f"; removed an older build's {', '.join(stale)}" if stale else ""))
    outputs = {name: outdir / name for name in names}
    return BuildResult(source, outdir, state.params, state.scan, state.repair, state.axis, state.draft,
                       state.lattice, state.solid, state.splint, state.report, outputs)


def _write_outputs(state: BuildState, report: dict, out: OutputFolder, source: str, params: DesignParams) -> None:
    """Every output file into the staging folder (tessellation and checks included), report last."""
    for name, lattice in (("draft_lattice.obj", state.draft), ("lattice.obj", state.lattice)):
        if lattice is not None:  # a shortened stage list may stop before the lattice
            write_lattice(lattice, out.path(name))
            state.outputs[name] = str(state.outdir / name)
    for name, writer in state.pending.items():
        state.stage = f"write {name}"
        checkpoint()
        start = time.perf_counter()
        writer(out.path(name))  # each writer goes through io.atomic_path
        state.outputs[name] = str(state.outdir / name)
        report["timings_s"][f"write {name}"] = round(time.perf_counter() - start, 3)
    names = sorted([*state.outputs, "report.json"])
    full = {
        "splintcad": __version__,
        "source": source,
        "input_hash": input_hash(source, params),
        "parameters": state.params.as_dict(),
        "units": None if state.repair is None else {"used": state.repair.units,
                                                    "inferred": state.repair.units_inferred},
        # Stage facts are in the scan's frame of work; add origin_mm for the file's frame.
        "frame": None if state.repair is None else {"origin_mm": list(state.repair.origin_mm)},
        "axis": None if state.axis is None else state.axis.as_dict(),
        "kind": None if state.region is None else state.region.kind,
        "landmarks": None if state.landmarks is None else state.landmarks.as_dict(),
        "lattice": None if state.lattice is None else measure(state.lattice).as_dict(),
        **report,
        "timings_s": {**report["timings_s"], "total": round(sum(report["timings_s"].values()), 3)},
        "outputs": names,
    }
    atomic_write(out.path("report.json"), to_json(full, indent=2).encode())
    state.report = jsonable(full)


def to_file_frame(state: BuildState) -> None:
    """Move what the stages made (in the scan's centred frame) back to the file's frame.

    The stages work with the scan centred on the origin (see
    :mod:`splintcad.mesh.scan`); outputs and the :class:`BuildResult` are where
    the scan was in its file (mm). Stage facts in ``report.json`` stay centred.
    """
    from dataclasses import replace

    origin = np.asarray(state.repair.origin_mm, float)
    if not origin.any():
        return
    for name in ("draft", "lattice"):
        lat = getattr(state, name)
        if lat is not None:
            surface = lat.surface
            if surface is not None:
                surface = replace(surface, vertices=surface.vertices + origin)
            setattr(state, name, replace(lat, vertices=lat.vertices + origin, surface=surface))
    state.scan = state.scan.copy()
    state.scan.apply_translation(origin)
    if state.axis is not None:
        state.axis = replace(state.axis, origin=state.axis.origin + origin)
    if state.solid is not None:
        from build123d import Location

        part = state.solid.part.moved(Location(tuple(origin)))
        part.label = state.solid.part.label
        state.solid = replace(state.solid, part=part)
    if state.splint is not None:
        state.splint = state.splint.moved(origin)  # its meshes move too: not made again


def _summary(name: str, state: BuildState, facts: dict) -> str:
    if name == "load":
        r = state.repair
        how = "inferred" if r.units_inferred else "given"
        return (f"{facts['vertices']} vertices, units {r.units} ({how}), "
                f"{r.dropped_components} debris pieces dropped, {r.filled_holes} holes filled")
    if name == "axis":
        return f"axis length {state.axis.length_mm:.1f} mm"
    if name == "region":
        return f"{facts['kind']} ({facts['reason']}); landmarks: {state.landmarks.summary()}"
    if name == "offset":
        return (f"offset {facts['offset_mm']:g} mm, deviation <= {facts['face_deviation_max_mm']:.2f} mm, "
                f"{facts['self_intersecting_faces']} self-intersecting faces")
    if name == "trim":
        return (f"{facts['kind']} patch {facts['distal_cut_mm']:.0f}-{facts['proximal_cut_mm']:.0f} mm from the "
                f"distal end, {facts['boundary_loops']} rims")
    if name == "remesh":
        return measure(state.draft).summary()
    if name == "optimize" and "after" in facts:
        return (f"{facts['mode']}, {facts['steps']} steps ({facts['stop']}), {facts['ears_dropped']} ear tips "
                f"dropped: {measure(state.lattice).summary()}")
    return facts.get("summary", "")
