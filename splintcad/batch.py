"""Many builds: scans from folders, globs and manifests, run in worker processes or on a Dask cluster.

One output folder per scan under the batch's output folder, and a summary of
every scan (``batch.csv`` and ``batch.json``: scan, status, error, kind, weight,
open area, stiffness, time). A scan is skipped when its folder holds a
complete build (its ``.complete`` manifest's hashes match the files) whose
``report.json`` records the :func:`~splintcad.fingerprint.input_hash` the build
would have (same scan bytes, same design, same version), so an
interrupted batch resumes where it stopped. A failing scan is recorded and
the batch goes on.

Memory is bounded: each local worker process holds one build at a time and is
replaced after every build (``max_tasks_per_child=1``; the processes are forked
from a server that has imported the CAD stack once). Each build's own B-rep
worker pool is limited so that ``jobs x solid workers`` stays within the cores.

Manifests, one row per scan (relative paths are relative to the manifest)::

    scan,name,spacing_mm,optimizer            # CSV: a header, then rows; an empty cell keeps the default
    wrist.stl,wrist,,
    example,example-fine,11,faithful

    [design]                                  # TOML: [design] for every row, then [[scans]] tables
    bar_radius_mm = 2.0
    [[scans]]
    scan = "wrist.stl"
    [[scans]]
    scan = "example"
    name = "example-fine"
    spacing_mm = 11

A row's fields win over the manifest's ``[design]``, which wins over the
command line's design flags and ``--config``.
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import io
import json
import multiprocessing
import os
import pickle
import subprocess
import sys
import time
import tomllib
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import __version__, pipeline
from .brep.workers import WORKERS_ENV
from .errors import InputError, SplintError
from .fingerprint import EXAMPLE, input_hash
from .guard import overrun_message, run_bounded
from .io import OutputFolder, atomic_write, is_complete
from .options import option, options
from .params import DesignParams
from .progress import listening

SCAN_SUFFIXES = (".stl", ".obj", ".ply")
MANIFEST_SUFFIXES = (".csv", ".toml")

COLUMNS = ("scan", "name", "status", "error", "kind", "weight_g", "open_area_pct", "stiffness_n_per_mm",
           "time_s", "outdir", "input_hash")
"""The columns of ``batch.csv`` (``batch.json`` rows carry these, plus ``error_kind`` and a traceback for bugs)."""


@dataclass(frozen=True)
class Job:
    """One scan to build: its source (a path or ``"example"``), output sub-folder name and design."""

    scan: str
    name: str
    params: DesignParams | None
    origin: str = ""         # where it came from, for messages (a manifest row)
    error: str = ""          # a bad row: recorded as failed without building
    max_seconds: float | None = None  # the build's time budget (pipeline.build's max_seconds)

    @property
    def hash(self) -> str | None:
        """The input hash, or None when the scan cannot be read (the build will say why)."""
        if self.params is None:
            return None
        try:
            return input_hash(self.scan, self.params)
        except OSError:
            return None


# ---------------------------------------------------------------- collecting jobs

def collect_jobs(inputs: Iterable[str | os.PathLike], params: DesignParams | None = None,
                 example: bool = False) -> list[Job]:
    """Jobs from scan files, folders (their STL/OBJ/PLY files), globs and manifests, in the given order.

    Output names are the scans' stems (or a manifest's ``name``), made unique
    by ``-2``, ``-3``... in order. Raises :class:`InputError` for an unreadable
    manifest, a folder without scans or a glob that matches none.
    """
    params = params or DesignParams()
    jobs: list[Job] = [Job(EXAMPLE, EXAMPLE, params)] if example else []
    for item in map(str, inputs):
        path = Path(item)
        if path.suffix.lower() in MANIFEST_SUFFIXES:
            jobs += read_manifest(path, params)
        elif path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in SCAN_SUFFIXES)
            if not found:
                raise InputError(path, f"no scans ({', '.join(SCAN_SUFFIXES)}) in this folder")
            jobs += [Job(str(p.resolve()), p.stem, params) for p in found]
        elif glob.has_magic(item):
            found = sorted(Path(p) for p in glob.glob(item, recursive=True)
                           if Path(p).is_file() and Path(p).suffix.lower() in SCAN_SUFFIXES)
            if not found:
                raise InputError(item, "this pattern matches no scan file")
            jobs += [Job(str(p.resolve()), p.stem, params) for p in found]
        elif item == EXAMPLE:
            jobs.append(Job(EXAMPLE, EXAMPLE, params))
        else:  # a scan file; a missing one fails as its build would
            jobs.append(Job(str(path.resolve()), path.stem, params))
    return _unique_names(jobs)


def read_manifest(path: str | os.PathLike, params: DesignParams | None = None) -> list[Job]:
    """The jobs of a CSV or TOML manifest (see the module docstring); ``params`` is the base design."""
    path = Path(path)
    params = params or DesignParams()
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(path, "no such manifest") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read the manifest ({exc})") from exc
    base_dir = path.parent
    if path.suffix.lower() == ".csv":
        rows = _csv_rows(path, text)
    else:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(path, f"not valid TOML ({exc})") from exc
        unknown = sorted(set(data) - {"design", "scans"})
        if unknown:
            raise InputError(path, f"unknown tables {unknown}; a manifest has [design] and [[scans]]")
        design = data.get("design", {})
        _check_fields(path, "[design]", set(design))
        try:
            params = params.replace(**design)
        except (TypeError, ValueError) as exc:
            raise InputError(path, f"[design]: {exc}") from exc
        scans = data.get("scans", [])
        if not isinstance(scans, list) or not all(isinstance(s, dict) for s in scans):
            raise InputError(path, "scans must be [[scans]] tables, each with scan = \"file\"")
        rows = []
        for i, table in enumerate(scans, 1):
            where = f"[[scans]] number {i}"
            if "scan" not in table:
                raise InputError(path, f"{where}: needs scan = \"file\" (or \"example\")")
            fields = {k: v for k, v in table.items() if k not in ("scan", "name")}
            _check_fields(path, where, set(fields))
            rows.append((where, str(table["scan"]), str(table.get("name") or ""), fields))
    if not rows:
        raise InputError(path, "the manifest lists no scans")
    jobs = []
    for where, scan, name, fields in rows:
        source = scan if scan == EXAMPLE else str((base_dir / scan).resolve())
        name = name or (EXAMPLE if scan == EXAMPLE else Path(scan).stem)
        try:
            jobs.append(Job(source, name, params.replace(**fields), f"{path}: {where}"))
        except (TypeError, ValueError) as exc:
            jobs.append(Job(source, name, None, f"{path}: {where}", f"{path}: {where}: {exc}"))
    return jobs


def _csv_rows(path: Path, text: str) -> list[tuple[str, str, str, dict]]:
    reader = csv.DictReader(io.StringIO(text))
    header = [h.strip() for h in reader.fieldnames or []]
    if "scan" not in header:
        raise InputError(path, f"the first line must name the columns, one of them 'scan' (got {header})")
    _check_fields(path, "header", set(header) - {"scan", "name"})
    rows = []
    for line, raw in enumerate(reader, 2):
        row = {(k or "").strip(): (v or "") for k, v in raw.items()}
        if None in raw:
            raise InputError(path, f"line {line}: more cells than columns")
        if not row.get("scan", "").strip():
            if any(v.strip() for v in row.values()):
                raise InputError(path, f"line {line}: no scan")
            continue  # a blank line
        fields = {}
        for key, cell in row.items():
            if key in ("scan", "name"):
                continue
            try:
                value = option(key).convert(cell)
            except ValueError as exc:
                raise InputError(path, f"line {line}: {exc}") from None
            if value is not None:
                fields[key] = value
        rows.append((f"line {line}", row["scan"].strip(), row.get("name", "").strip(), fields))
    return rows


def _check_fields(path: Path, where: str, keys: set[str]) -> None:
    known = {o.name for o in options()}
    unknown = sorted(keys - known)
    if unknown:
        raise InputError(path, f"{where}: unknown design parameters {unknown}; known: {sorted(known)}")


def _unique_names(jobs: list[Job]) -> list[Job]:
    seen: dict[str, int] = {}
    out = []
    for job in jobs:
        n = seen.get(job.name, 0) + 1
        seen[job.name] = n
        out.append(job if n == 1 else dataclasses.replace(job, name=f"{job.name}-{n}"))
    return out


# ---------------------------------------------------------------- one build

def summary_row(report: dict, scan: str = "", outdir: str = "", name: str = "", status: str = "ok",
                error: str = "") -> dict:
    """A summary row of one build's report: the ``batch.csv`` columns (figures a build lacks stay empty)."""
    stages = report.get("stages", {})
    weight = _dig(stages, "splint", "total_weight_g")
    if weight is None:
        weight = _dig(stages, "solid", "weight_g")
    open_area = _dig(report, "lattice", "open_area_fraction")
    return {
        "scan": scan or report.get("source", ""),
        "name": name or (Path(outdir).name if outdir else ""),
        "status": status,
        "error": error,
        "kind": _find_kind(report),
        "weight_g": weight,
        "open_area_pct": None if open_area is None else round(100 * open_area, 2),
        "stiffness_n_per_mm": _find_stiffness(report),
        "time_s": _dig(report, "timings_s", "total"),
        "outdir": outdir,
        "input_hash": report.get("input_hash"),
    }


def build_job(job: Job, outdir: str, solid_workers: int | None = None) -> dict:
    """Build one job into ``outdir`` and return its summary row; never raises for a failed build.

    Runs in a worker process. A :class:`SplintError` is a failed row with its
    message (``error_kind`` "input"); any other exception one with the
    traceback (``error_kind`` "internal": a bug to report).
    """
    if solid_workers is not None:
        os.environ[WORKERS_ENV] = str(solid_workers)
    if job.max_seconds is None:
        return _build_row(job, outdir)
    # A hard limit: the build runs in a child process, killed when a long C++ call overruns the budget.
    start = time.perf_counter()
    outcome = run_bounded(lambda: _build_row(job, outdir), job.max_seconds)
    if isinstance(outcome.value, dict):
        return outcome.value
    if not outcome.killed:
        return _crash_row(job, outdir, f"exit status {outcome.exit_code}")
    OutputFolder(outdir).remove_leftovers()
    return {"scan": job.scan, "name": job.name, "outdir": outdir, "status": "failed", "error_kind": "input",
            "error": f"{job.scan}: {overrun_message(job.max_seconds, 'max_seconds')}",
            "time_s": round(time.perf_counter() - start, 3)}


def _build_row(job: Job, outdir: str) -> dict:
    """:func:`build_job`'s build, here in this process."""
    start = time.perf_counter()
    row = {"scan": job.scan, "name": job.name, "outdir": outdir}
    try:
        with listening(None):
            result = pipeline.build(job.scan, outdir, job.params, progress=None, max_seconds=job.max_seconds)
        report = result.report if hasattr(result, "report") else result[1]
        return {**summary_row(report, job.scan, outdir, job.name), "error_kind": ""}
    except SplintError as exc:
        return {**row, "status": "failed", "error": str(exc), "error_kind": "input",
                "time_s": round(time.perf_counter() - start, 3)}
    except Exception as exc:  # noqa: BLE001 - recorded; the batch goes on
        return {**row, "status": "failed", "error": f"internal error: {type(exc).__name__}: {exc} (a bug in "
                                                    f"splintcad: its traceback is in batch.json; please report it)",
                "error_kind": "internal", "traceback": traceback.format_exc(),
                "time_s": round(time.perf_counter() - start, 3)}


def up_to_date(outdir: str | os.PathLike, want_hash: str | None) -> dict | None:
    """The report of a complete build in ``outdir`` made with ``want_hash``, else None.

    Complete: the folder's ``.complete`` manifest lists every file with the
    SHA-256 it still has (:func:`splintcad.io.is_complete`), and its
    ``report.json`` records the input hash.
    """
    outdir = Path(outdir)
    if want_hash is None or not is_complete(outdir):
        return None
    try:
        report = json.loads((outdir / "report.json").read_text())
    except (OSError, ValueError):
        return None
    return report if isinstance(report, dict) and report.get("input_hash") == want_hash else None


# ---------------------------------------------------------------- the batch

Listener = Callable[[str, int, "int | None", str], None]


def run_batch(jobs: list[Job], output: str | os.PathLike, workers: int = 1, dask: str | None = None,
              force: bool = False, solid_workers: int | None = None, max_seconds: float | None = None,
              listener: Listener | None = None, log: Callable[[str], None] | None = None) -> dict:
    """Build ``jobs`` into ``output/<job.name>/``; return the summary (also written as batch.csv/json).

    Args:
        workers: local worker processes (each builds one scan at a time).
        dask: a dask.distributed scheduler address; the builds then run there
            (paths must be visible to the workers under the same names).
        force: rebuild scans that are up to date.
        solid_workers: B-rep worker processes inside each build; default
            ``$SPLINTCAD_WORKERS``, else ``cores // workers`` (at most 2)
            locally and 1 on Dask (or the Dask worker's ``$SPLINTCAD_WORKERS``).
        max_seconds: each build's time budget (one over it fails; None: no limit).
        listener: a :mod:`splintcad.progress` listener, told ``("batch", done, total, detail)``.
        log: called with one line per finished scan.
    """
    output = Path(output).resolve()
    output.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows: list[dict | None] = [None] * len(jobs)
    todo: list[tuple[int, Job, str]] = []
    for i, job in enumerate(jobs):
        outdir = output / job.name
        if job.error:
            rows[i] = {"scan": job.scan, "name": job.name, "status": "failed", "error": job.error,
                       "error_kind": "input", "outdir": str(outdir)}
            continue
        report = None if force else up_to_date(outdir, job.hash)
        if report is not None:
            rows[i] = {**summary_row(report, job.scan, str(outdir), job.name, status="skipped"), "error_kind": ""}
        else:
            todo.append((i, job if max_seconds is None else dataclasses.replace(job, max_seconds=max_seconds),
                         str(outdir)))
    done = len(jobs) - len(todo)

    def tell() -> None:
        failed = sum(1 for r in rows if r and r["status"] == "failed")
        if listener:
            listener("batch", sum(r is not None for r in rows), len(jobs), f"{failed} failed" if failed else "")

    tell()
    if log:
        for r in rows:
            if r is not None:
                log(_line(r, sum(x is not None for x in rows), len(jobs)))
    if todo:
        if solid_workers is None and os.environ.get(WORKERS_ENV, "").isdigit():
            solid_workers = max(1, int(os.environ[WORKERS_ENV]))
        if dask:
            runner = _run_dask(todo, dask, solid_workers)
        else:
            if solid_workers is None:
                solid_workers = max(1, min(2, (os.cpu_count() or 1) // max(1, min(workers, len(todo)))))
            runner = _run_local(todo, workers, solid_workers)
        for i, row in runner:
            rows[i] = row
            done += 1
            tell()
            if log:
                log(_line(row, done, len(jobs)))
            _write_summary(output, rows, jobs, workers, dask, time.perf_counter() - t0)
    return _write_summary(output, rows, jobs, workers, dask, time.perf_counter() - t0)


def status_exit_code(summary: dict) -> int:
    """0 when no scan failed; 1 when a failure was internal (a bug or a crash); else 2 (bad input)."""
    failed = [r for r in summary["rows"] if r["status"] == "failed"]
    if not failed:
        return 0
    return 1 if any(r.get("error_kind") in ("internal", "crash") for r in failed) else 2


def _line(row: dict, done: int, total: int) -> str:
    head = f"[{done}/{total}] {row['status']:<7} {row['name']}"
    if row["status"] == "failed":
        return f"{head}: {row['error']}"
    figures = [f"{row['weight_g']:.1f} g" if row.get("weight_g") is not None else "",
               f"open area {row['open_area_pct']:.1f} %" if row.get("open_area_pct") is not None else "",
               f"{row['kind']}" if row.get("kind") else "",
               f"{row['time_s']:.1f} s" if row.get("time_s") is not None and row["status"] == "ok" else ""]
    return f"{head}  " + ", ".join(f for f in figures if f)


def _write_summary(output: Path, rows: list[dict | None], jobs: list[Job], workers: int, dask: str | None,
                   wall_s: float) -> dict:
    final = [r if r is not None else {"scan": j.scan, "name": j.name, "status": "pending",
                                      "outdir": str(output / j.name)} for r, j in zip(rows, jobs, strict=True)]
    counts = {s: sum(r["status"] == s for r in final) for s in ("ok", "skipped", "failed", "pending")}
    summary = {"splintcad": __version__, "output": str(output), "scans": len(jobs),
               "runner": f"dask {dask}" if dask else f"{workers} local worker processes",
               "counts": counts, "wall_s": round(wall_s, 2),
               "rows": [{c: r.get(c) for c in COLUMNS} | {k: r[k] for k in ("error_kind", "traceback") if r.get(k)}
                        for r in final]}
    atomic_write(output / "batch.json", (json.dumps(summary, indent=2) + "\n").encode())
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for r in final:
        writer.writerow({c: "" if r.get(c) is None else r.get(c) for c in COLUMNS})
    atomic_write(output / "batch.csv", buf.getvalue().encode())
    return summary


# ---------------------------------------------------------------- runners

def _mp_context() -> multiprocessing.context.BaseContext:
    """forkserver where there is one: workers are forked from a server that imported the CAD stack once."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["splintcad.batch", "splintcad.brep.solid", "splintcad.parts.splint"])
        return ctx
    return multiprocessing.get_context("spawn")


def _crash_row(job: Job, outdir: str, why: str) -> dict:
    return {"scan": job.scan, "name": job.name, "outdir": outdir, "status": "failed", "error_kind": "crash",
            "error": f"the worker process died ({why}): out of memory, or a crash in a library"}


def _run_local(todo: list[tuple[int, Job, str]], workers: int, solid_workers: int,
               build: Callable[..., dict] = build_job) -> Iterator[tuple[int, dict]]:
    """Rows as builds finish, in worker processes (a fresh one per build).

    A worker that dies (a crash in OCCT, the kernel's out-of-memory killer)
    breaks the pool and the builds running beside it; those are run again one
    at a time, so only the scan that kills its worker is recorded as failed.
    """
    ctx = _mp_context()
    again: list[tuple[int, Job, str]] = []
    with ProcessPoolExecutor(max(1, min(workers, len(todo))), mp_context=ctx, max_tasks_per_child=1,
                             initializer=_init_worker, initargs=(solid_workers,)) as pool:
        futures = {pool.submit(build, job, outdir, solid_workers): (i, job, outdir) for i, job, outdir in todo}
        try:
            for fut in as_completed(futures):
                i, job, outdir = futures[fut]
                try:
                    yield i, fut.result()
                except BrokenProcessPool:
                    again.append((i, job, outdir))
        except BaseException:
            _stop(pool)
            raise
    for i, job, outdir in sorted(again):
        with ProcessPoolExecutor(1, mp_context=ctx, max_tasks_per_child=1,
                                 initializer=_init_worker, initargs=(solid_workers,)) as pool:
            try:
                yield i, pool.submit(build, job, outdir, solid_workers).result()
            except BrokenProcessPool as exc:
                yield i, _crash_row(job, outdir, str(exc) or "killed")
            except BaseException:
                _stop(pool)
                raise


def _init_worker(solid_workers: int) -> None:
    os.environ[WORKERS_ENV] = str(solid_workers)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the running workers (on an interrupt)."""
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.terminate()


def _run_dask(todo: list[tuple[int, Job, str]], address: str,
              solid_workers: int | None) -> Iterator[tuple[int, dict]]:
    """Rows as builds finish on a dask.distributed cluster, one task per scan."""
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise SplintError("--dask needs dask.distributed: pip install 'splintcad[dask]'") from None
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise SplintError(f"--dask {address}: cannot reach the Dask scheduler ({exc})") from exc
    with client:
        futures = {client.submit(build_in_subprocess, job, outdir, solid_workers, pure=False,
                                 key=f"splintcad-{job.name}-{i}"): (i, job, outdir)
                   for i, job, outdir in todo}
        for fut in dask_completed(futures):
            i, job, outdir = futures[fut]
            try:
                yield i, fut.result()
            except Exception as exc:  # noqa: BLE001 - the task itself failed (worker lost, ...)
                yield i, _crash_row(job, outdir, f"{type(exc).__name__}: {exc}")


def build_in_subprocess(job: Job, outdir: str, solid_workers: int | None = None) -> dict:
    """:func:`build_job` in a fresh Python process (the Dask task).

    Dask's worker processes are daemons, which may not start the B-rep stage's
    process pool, and run tasks in threads; a child process gives the build a
    main thread and pool of its own and gives its memory back when it ends.
    """
    env = dict(os.environ)
    if solid_workers is not None:
        env[WORKERS_ENV] = str(solid_workers)
    else:
        env.setdefault(WORKERS_ENV, "1")  # the cluster runs builds side by side already
    proc = subprocess.run([sys.executable, "-c", "from splintcad.batch import _child; _child()"],
                          input=pickle.dumps((job, outdir, solid_workers)), capture_output=True, env=env)
    if proc.returncode != 0 or not proc.stdout:
        tail = proc.stderr.decode(errors="replace").strip().splitlines()[-3:]
        return _crash_row(job, outdir, f"exit code {proc.returncode}: {' '.join(tail)}")
    return pickle.loads(proc.stdout)


def _child() -> None:
    """Entry point of :func:`build_in_subprocess`'s child: a pickled job on stdin, its row on stdout."""
    job, outdir, solid_workers = pickle.loads(sys.stdin.buffer.read())
    stdout = sys.stdout.buffer
    sys.stdout = sys.stderr  # stray prints must not corrupt the pickled row
    row = build_job(job, outdir, solid_workers)
    stdout.write(pickle.dumps(row))
    stdout.flush()


# ---------------------------------------------------------------- report lookups

def _dig(d: Any, *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _find_kind(report: dict) -> str | None:
    """The splint kind (wrist, sleeve, ...): top level, or in a stage's facts."""
    if isinstance(report.get("kind"), str):
        return report["kind"]
    for facts in (report.get("stages") or {}).values():
        if isinstance(facts, dict):
            for key in ("kind", "splint_kind"):
                if isinstance(facts.get(key), str):
                    return facts[key]
            region = facts.get("region")
            if isinstance(region, dict) and isinstance(region.get("kind"), str):
                return region["kind"]
    return None


def _find_stiffness(report: dict) -> float | None:
    """The bending stiffness (N/mm), wherever the strength analysis recorded its ``bending`` case."""
    stack = [report]
    while stack:
        d = stack.pop()
        bending = d.get("bending")
        if isinstance(bending, dict):
            for key, value in bending.items():
                if key.startswith("stiffness") and isinstance(value, (int, float)) and not isinstance(value, bool):
                    return float(value)
        stack.extend(v for v in d.values() if isinstance(v, dict))
    return None
