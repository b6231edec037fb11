"""Output folders all new or untouched (staging, one-step publish, manifest last), file checks, strict JSON."""

from __future__ import annotations

import json
import os
import signal
import sys

import pytest

from splintcad.errors import InputError, OutputError
from splintcad.io import MANIFEST, OutputFolder, check_mesh_file, is_complete, read_manifest, to_json


def _snapshot(folder):
    if not folder.exists():
        return None
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _build(out, files: dict[str, bytes]):
    """What a build does with its folder: stage every file, then publish."""
    folder = OutputFolder(out)
    folder.check(files)
    with folder:
        for name, data in files.items():
            folder.path(name).write_bytes(data)
        stale = folder.stale(files)
        folder.publish()
    return stale


NEW = {"lattice.obj": b"new lattice", "top.stl": b"new top", "report.json": b'{"splintcad": "new"}'}


def _old_build(out):
    _build(out, {"lattice.obj": b"old lattice", "top.stl": b"old top", "splint.stl": b"old single part",
                 "report.json": b'{"splintcad": "old"}'})


def _failing_build(out):
    """A build that stages a file and then fails."""
    folder = OutputFolder(out)
    with pytest.raises(RuntimeError):
        with folder:
            folder.path("lattice.obj").write_bytes(b"half")
            raise RuntimeError("a late stage failed")


def _leftovers(out):
    return [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]


def test_fresh_folder_is_published_whole(tmp_path):
    out = tmp_path / "deep" / "out"
    assert _build(out, NEW) == []
    assert _snapshot(out) == {**NEW, MANIFEST: (out / MANIFEST).read_bytes()}
    assert is_complete(out) and set(read_manifest(out)) == set(NEW)
    assert not _leftovers(out)
    assert oct(out.stat().st_mode & 0o777) == oct(0o777 & ~_umask())


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_older_build_is_replaced_and_its_stale_files_removed(tmp_path):
    out = tmp_path / "out"
    _old_build(out)
    assert _build(out, NEW) == ["splint.stl"]
    assert set(_snapshot(out)) == {*NEW, MANIFEST} and is_complete(out)
    assert not _leftovers(out)


def test_build_of_an_older_version_without_manifest_is_recognised(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.json").write_text(json.dumps({"splintcad": "0.0.1", "outputs": ["splint.stl"]}))
    (out / "splint.stl").write_bytes(b"stale")
    assert _build(out, NEW) == ["splint.stl"]
    assert set(_snapshot(out)) == {*NEW, MANIFEST}


def test_other_files_of_the_user_are_kept(tmp_path):
    out = tmp_path / "out"
    _old_build(out)
    (out / "notes.txt").write_text("mine")
    (out / "renders").mkdir()
    (out / "renders" / "a.png").write_bytes(b"png")
    assert _build(out, NEW) == ["splint.stl"]
    snap = _snapshot(out)
    assert snap["notes.txt"] == b"mine" and snap["renders/a.png"] == b"png" and "splint.stl" not in snap
    assert is_complete(out) and not _leftovers(out)


def test_folder_that_cannot_take_the_build_is_refused_before_any_work(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        OutputFolder(a_file).check()
    with pytest.raises(OutputError, match="is a file"):
        OutputFolder(a_file / "out").check()
    out = tmp_path / "out"
    (out / "bottom.stl").mkdir(parents=True)
    with pytest.raises(OutputError, match="bottom.stl: is a folder"):
        OutputFolder(out).check(["bottom.stl"])
    deep = tmp_path / "x" / "y" / "out"
    OutputFolder(deep).check()
    assert not (tmp_path / "x").exists()  # the check leaves nothing behind


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_unwritable_parent_is_refused(tmp_path):
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o500)
    try:
        with pytest.raises(OutputError, match="no permission"):
            OutputFolder(parent / "out").check()
    finally:
        parent.chmod(0o700)


def _parent_read_only(monkeypatch, parent):
    """Make staging folders in ``parent`` fail as a read-only folder would (the suite may run as root,
    who may write anywhere)."""
    import tempfile

    real = tempfile.mkdtemp

    def mkdtemp(*args, dir=None, **kwargs):
        if dir is not None and os.path.realpath(dir) == os.path.realpath(parent):
            raise PermissionError(13, "Permission denied", str(dir))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkdtemp", mkdtemp)


def test_read_only_parent_with_a_writable_output_folder_stages_inside_it(tmp_path, monkeypatch):
    """A clinic's shared folder may be read-only while each patient's folder is writable: the build
    stages inside OUT and publishes file by file, the manifest last; the user's own files stay."""
    out = tmp_path / "out"
    _old_build(out)
    (out / "notes.txt").write_bytes(b"mine")
    _parent_read_only(monkeypatch, tmp_path)
    stale = _build(out, NEW)
    assert stale == ["splint.stl"]
    assert _snapshot(out) == {**NEW, "notes.txt": b"mine", MANIFEST: (out / MANIFEST).read_bytes()}
    assert is_complete(out) and sorted(read_manifest(out)) == sorted(NEW)
    assert not _leftovers(out) and not [p for p in out.iterdir() if p.name.startswith(".out.splintcad-")]
    # A failing build staged inside OUT leaves it as it was.
    before = _snapshot(out)
    _failing_build(out)
    assert _snapshot(out) == before and sorted(p.name for p in out.iterdir()) == sorted(before)


def test_read_only_parent_without_the_output_folder_is_refused(tmp_path, monkeypatch):
    _parent_read_only(monkeypatch, tmp_path)
    with pytest.raises(OutputError, match="no permission"):
        OutputFolder(tmp_path / "out").check()


def test_leftovers_of_a_killed_process_are_removed(tmp_path):
    out = tmp_path / "out"
    _old_build(out)
    dead = tmp_path / f".out.splintcad-{2**22 + 12345}-abc"  # no such pid (above Linux's pid_max default)
    mine = tmp_path / f".out.splintcad-{os.getpid()}-abc"
    dead.mkdir(), mine.mkdir()
    OutputFolder(out).remove_leftovers()
    assert not dead.exists() and mine.exists()
    OutputFolder(out).remove_leftovers(pid=os.getpid())
    assert not mine.exists()


def test_failure_while_staging_leaves_everything_as_it_was(tmp_path):
    out = tmp_path / "out"
    _old_build(out)
    before = _snapshot(out)
    _failing_build(out)
    assert _snapshot(out) == before and not _leftovers(out)


@pytest.mark.parametrize("old", [False, True, "foreign"])
def test_killed_at_any_line_of_the_publish_leaves_old_or_new(tmp_path, old):
    """SIGKILL at every line io.py runs while staging and publishing (forked children): the folder is then
    the older build untouched or the new one complete, and the next build removes what the killed one left."""
    out = tmp_path / "out"
    if old:
        _old_build(out)
    if old == "foreign":
        (out / "notes.txt").write_text("mine")
    before = _snapshot(out)
    outcomes = set()
    for kill_at in range(1, 400, 3):
        pid = os.fork()
        if pid == 0:  # the child: a build that dies at line `kill_at` of io.py
            count = [0]

            def trace(frame, event, arg):
                if frame.f_code.co_filename.endswith(os.path.join("splintcad", "io.py")):
                    if event == "line":
                        count[0] += 1
                        if count[0] == kill_at:
                            os.kill(os.getpid(), signal.SIGKILL)
                    return trace
                return None

            sys.settrace(trace)
            try:
                _build(out, NEW)
            finally:
                sys.settrace(None)
            os._exit(0)
        _, status = os.waitpid(pid, 0)
        killed = os.WIFSIGNALED(status)
        now = _snapshot(out)
        if now == before:
            outcomes.add("old")
        else:
            assert is_complete(out), (kill_at, sorted(now or ()))
            assert {k: v for k, v in now.items() if k in NEW} == NEW
            outcomes.add("new")
        OutputFolder(out).check()  # the next build's check removes a killed build's staging folder
        assert not _leftovers(out), kill_at
        if not killed:
            break
        if now != before:  # published: start again from the old state
            import shutil

            shutil.rmtree(out)
            if old:
                _old_build(out)
            if old == "foreign":
                (out / "notes.txt").write_text("mine")
    assert outcomes == {"old", "new"}


def test_signals_are_held_while_publishing(tmp_path):
    """A SIGTERM that arrives in the middle of the publish is delivered after it: the folder is complete."""
    out = tmp_path / "out"
    _old_build(out)
    pid = os.fork()
    if pid == 0:
        import splintcad.io as sio

        real = sio._exchange

        def exchange(a, b):
            os.kill(os.getpid(), signal.SIGTERM)
            return real(a, b)

        sio._exchange = exchange
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        _build(out, NEW)
        os._exit(0)
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGTERM
    assert is_complete(out) and (out / "top.stl").read_bytes() == b"new top"


def test_mesh_file_checks_say_what_is_wrong(tmp_path):
    cases = {
        "random.stl": (os.urandom(5000), "not a valid STL"),
        "short.stl": (b"abc", "shorter than a binary STL header"),
        "empty.obj": (b"", "is empty"),
        "binary.obj": (bytes(range(256)) * 10, "not a text OBJ"),
        "bad.ply": (b"solid x", "not a PLY"),
        "scan.xyz": (b"1 2 3", "unsupported format"),
    }
    for name, (data, words) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(InputError, match=words):
            check_mesh_file(tmp_path / name)
    import trimesh

    mesh = trimesh.creation.icosphere()
    mesh.export(tmp_path / "ok.stl")
    check_mesh_file(tmp_path / "ok.stl")
    data = (tmp_path / "ok.stl").read_bytes()
    (tmp_path / "truncated.stl").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated"):
        check_mesh_file(tmp_path / "truncated.stl")
    mesh.export(tmp_path / "ok.obj")
    check_mesh_file(tmp_path / "ok.obj")
    (tmp_path / "dir.stl").mkdir()
    with pytest.raises(InputError, match="is a folder"):
        check_mesh_file(tmp_path / "dir.stl")
    with pytest.raises(InputError, match="no such file"):
        check_mesh_file(tmp_path / "missing.stl")


def test_json_is_strict():
    import numpy as np

    text = to_json({"a": float("nan"), "b": np.float64(1.5), "c": np.array([np.inf, 2.0]), "d": np.int64(3)})
    assert json.loads(text) == {"a": None, "b": 1.5, "c": [None, 2.0], "d": 3}


def test_without_an_atomic_exchange_files_are_renamed_in_with_the_manifest_last(tmp_path, monkeypatch):
    import splintcad.io as sio

    out = tmp_path / "out"
    _old_build(out)
    (out / "notes.txt").write_text("mine")
    order = []
    real_replace = os.replace
    monkeypatch.setattr(sio, "_exchange", lambda a, b: False)
    monkeypatch.setattr(sio.os, "replace", lambda a, b: (order.append(os.path.basename(b)), real_replace(a, b)))
    assert _build(out, NEW) == ["splint.stl"]
    assert order[-1] == MANIFEST and set(order[:-1]) == set(NEW)
    snap = _snapshot(out)
    assert snap["notes.txt"] == b"mine" and "splint.stl" not in snap and is_complete(out)
    assert not _leftovers(out)
