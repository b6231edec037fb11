"""A build stopped by a signal or its time budget: the output folder is untouched or complete, no
staging folder and no worker process is left, and the user gets one line saying what happened."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from splintcad.io import OutputFolder, is_complete

CLI = [sys.executable, "-c", "import sys; from splintcad.cli import main; sys.exit(main())"]


def _snapshot(folder: Path):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _old_build(out: Path) -> dict:
    """An older build in ``out`` (small files and its manifest), as the folder looks before the new build."""
    folder = OutputFolder(out)
    with folder:
        for name in ("lattice.obj", "top.stl", "splint.stl", "report.json"):
            folder.path(name).write_text(f"old {name}\n")
        folder.publish()
    return _snapshot(out)


def _session_processes(sid: int) -> list[int]:
    """Live processes of session ``sid`` (the build and everything it started)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if fields[0] != "Z" and int(fields[3]) == sid:  # state, ppid, pgrp, session
            found.append(int(entry.name))
    return found


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _start(out: Path, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([*CLI, "build", "--example", "-o", str(out), *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)


def _wait_for_line(proc: subprocess.Popen, prefix: str, timeout: float = 600) -> list[str]:
    lines = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"build ended before {prefix!r}: {lines} {proc.stderr.read()}")
        lines.append(line)
        if line.startswith(prefix):
            return lines
    raise AssertionError(f"no {prefix!r} within {timeout} s")


def _check_after(proc: subprocess.Popen, out: Path, before: dict) -> str:
    try:
        proc.wait(120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise AssertionError("the build did not stop within 120 s of the signal")
    _, err = proc.communicate()
    deadline = time.monotonic() + 10
    while _session_processes(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = _session_processes(proc.pid)
    if left:
        os.killpg(proc.pid, signal.SIGKILL)
    assert not left, f"processes outlived the build: {left}"
    now = _snapshot(out) if out.exists() else None
    assert now == before or is_complete(out), sorted(now or ())
    OutputFolder(out).check()  # what the next build does first: removes a SIGKILLed build's staging folder
    assert not out.parent.exists() or not [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]
    return err


# (signal, the progress line after which it is sent, wait for worker processes first)
KILLS = [
    (signal.SIGTERM, "[ optimize]", True),   # in the B-rep stage, workers running
    (signal.SIGINT, "[     load]", False),   # in the axis stage
    (signal.SIGKILL, "[ optimize]", True),   # workers die with their parent (PR_SET_PDEATHSIG)
    (signal.SIGHUP, "[     axis]", False),   # in the offset stage
]


@pytest.mark.slow
@pytest.mark.parametrize("signum, after, workers", KILLS, ids=[f"{s.name}-{a.strip('[ ]')}" for s, a, _ in KILLS])
def test_a_killed_build_leaves_the_folder_old_and_no_process(tmp_path, signum, after, workers):
    out = tmp_path / "out"
    before = _old_build(out)
    # Coarse struts keep the build short; the B-rep stage still runs on a worker pool.
    proc = _start(out, "--spacing", "22", "--optimizer", "off")
    try:
        _wait_for_line(proc, after)
        if workers:
            deadline = time.monotonic() + 300
            while not _children(proc.pid) and time.monotonic() < deadline and proc.poll() is None:
                time.sleep(0.05)
            assert _children(proc.pid), "no worker pool seen"
        # A random moment within the stage (seeded per case: the same moments on every run).
        time.sleep(random.Random(f"{signum.name}{after}").uniform(0.5, 2.0))
        ignored = int(next(line for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines()
                           if line.startswith("SigIgn")).split()[1], 16)
        if ignored & (1 << (signum - 1)):
            pytest.skip(f"{signum.name} is ignored by this test runner's process (inherited)")
        proc.send_signal(signum)
        err = _check_after(proc, out, before)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    if signum != signal.SIGKILL:
        assert proc.returncode == 128 + signum, err
        assert err.strip().splitlines()[-1] == f"splintcad: interrupted by {signum.name}; nothing was written", err
        assert "Traceback" not in err
        assert _snapshot(out) == before


@pytest.mark.slow
def test_time_budget_stops_the_build_cleanly(tmp_path):
    out = tmp_path / "out"
    before = _old_build(out)
    proc = _start(out, "--max-seconds", "0.5")  # runs out in the first stages (Python code: stops at once)
    err = _check_after(proc, out, before)
    assert proc.returncode == 2, err
    line = err.strip().splitlines()[-1]
    assert line.startswith("splintcad: error: built-in example: the build ran past its time budget of 0.5 s")
    assert _snapshot(out) == before


STUCK = """
import signal, sys, time
from splintcad import pipeline
from splintcad.cli import main

def stuck(state):  # a long C++ call: signals wait until it returns, so no handler can run
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM, signal.SIGINT, signal.SIGTERM, signal.SIGHUP})
    time.sleep(120)

pipeline.STAGES = [("stuck", stuck), *pipeline.STAGES]  # first: the example's load alone may take 2 s
sys.exit(main(sys.argv[1:]))
"""


def test_time_budget_kills_a_build_stuck_where_it_cannot_be_interrupted(tmp_path):
    """--max-seconds is a hard limit: a stage that never lets the budget be noticed is killed (with its
    process group) shortly after the budget; the output folder and its missing parents are left as they were."""
    from splintcad.guard import hard_grace

    out = tmp_path / "new" / "out"
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-c", STUCK, "build", "--example", "-o", str(out),
                             "--max-seconds", "2", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    err = _check_after(proc, out, None)
    assert proc.returncode == 2, err
    assert time.monotonic() - t0 < 2 + hard_grace(2) + 25  # the kill comes at 2 + grace s (imports add a few)
    assert err.strip().splitlines()[-1].startswith(
        "splintcad: error: built-in example: the build ran past its time budget of 2 s (--max-seconds) inside a "
        "step that cannot be interrupted"), err
    assert "Traceback" not in err and not (tmp_path / "new").exists()


def test_run_bounded_returns_the_value_and_what_was_printed_to_redirected_streams():
    import contextlib
    import io

    from splintcad.guard import run_bounded

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        outcome = run_bounded(lambda: print("built") or print("note", file=sys.stderr) or {"rows": 3}, 30)
    assert outcome.value == {"rows": 3} and not outcome.killed and outcome.exit_code == 0
    assert out.getvalue() == "built\n" and err.getvalue() == "note\n"
    t0 = time.monotonic()
    outcome = run_bounded(lambda: signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM}) or time.sleep(60), 0.5)
    assert outcome.killed and outcome.value is None and time.monotonic() - t0 < 10


def test_budget_between_stages_in_process(tmp_path):
    """``build(max_seconds=...)`` in process: BudgetError naming the stage, the old folder untouched."""
    from splintcad.errors import BudgetError
    from splintcad.pipeline import build

    out = tmp_path / "out"
    before = _old_build(out)

    def slow_stage(state):
        time.sleep(5)
        return {}

    with pytest.raises(BudgetError, match=r"time budget of 0.3 s .* in stage slow"):
        build("example", out, stages=[("slow", slow_stage)], progress=None, max_seconds=0.3)
    assert _snapshot(out) == before
    assert signal.getsignal(signal.SIGALRM) in (signal.SIG_DFL, None)  # the guard put things back
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_meshlab_refusing_a_mesh_is_our_error(tmp_path):
    """A MeshLab filter refusing the scan (e.g. "not 2-manifold") is a StageError naming the scan and the stage."""
    import pymeshlab

    from splintcad.errors import StageError
    from splintcad.pipeline import build, stage_load

    def refuse(state):
        raise pymeshlab.PyMeshLabException("Failed to apply filter: the mesh is not 2-manifold")

    out = tmp_path / "out"
    with pytest.raises(StageError) as info:
        build("example", out, stages=[("load", stage_load), ("offset", refuse)], progress=None)
    assert str(info.value).startswith("built-in example: stage offset: MeshLab cannot process the mesh")
    assert "not 2-manifold" in str(info.value) and not out.exists()


def test_a_tiny_spacing_on_a_big_patch_is_refused_before_remeshing(example_draft_state):
    from splintcad.errors import InputError
    from splintcad.params import DesignParams
    from splintcad.pipeline import BuildState, stage_remesh

    state, _ = example_draft_state
    small = BuildState("example", DesignParams(spacing_mm=2.05, bar_radius_mm=0.5), patch=state.patch)
    with pytest.raises(InputError, match=r"would make about \d+ nodes \(at most 8000\)"):
        stage_remesh(small)


@pytest.mark.slow
def test_a_scan_with_non_manifold_edges_is_repaired_at_load(tmp_path):
    """The development set's foot scan (thousands of non-manifold edges, which MeshLab's filters
    refused before they were split): it loads, each repair counted."""
    from splintcad.pipeline import DRAFT_STAGES, build

    scan = Path(__file__).resolve().parents[2] / "shared" / "data" / "scans" / "foot_ankle_scandiff.stl"
    if not scan.is_file():
        pytest.skip(f"development scans not available ({scan})")
    result = build(scan, tmp_path / "out", stages=DRAFT_STAGES[:1], progress=None)
    repair = result.repair
    assert repair.non_manifold_edges > 1000 and repair.dropped_components > 100
    assert result.report["stages"]["load"]["repair"]["non_manifold_edges"] == repair.non_manifold_edges
