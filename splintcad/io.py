"""Atomic file output: a result file is either complete or absent, an output folder all old or all new.

:func:`atomic_path` writes one file through a temporary file and a rename.
:class:`OutputFolder` stages every file of a build in a temporary folder beside
``OUT`` and publishes them in one step:

- ``OUT`` absent or empty: the staging folder is renamed onto it;
- ``OUT`` exists: the user's own files in it (anything an older build did not
  write) are hard-linked into the staging folder, the two folders are
  exchanged atomically (Linux ``renameat2(RENAME_EXCHANGE)``) and the old one
  is removed, with the older build's files this build does not write;
- where that cannot be done (no atomic exchange on this file system, links
  refused, the current directory inside ``OUT``, or ``OUT``'s parent not
  writable, so that the staging folder sits inside ``OUT``): the old manifest
  is removed first, the files are renamed in one by one, the older build's
  files this build does not write are removed, and the manifest is written last.

The manifest ``OUT/.complete`` (JSON: each file's SHA-256) is the last file
written, so a folder with a manifest whose hashes match is one complete build.
Signals are held during the publish step, so SIGINT/SIGTERM cannot split it.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import hashlib
import json
import math
import os
import shutil
import signal
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, OutputError

MANIFEST = ".complete"
#: Files an older splintcad build may have left in an output folder (recognised as
#: its own without a manifest when a ``report.json`` of splintcad's sits beside them).
KNOWN_OUTPUTS = ("draft_lattice.obj", "lattice.obj", "splint.step", "splint.stl", "top.stl", "bottom.stl",
                 "splint.3mf", "report.json")
_STAGING = ".splintcad-"  # staging folders: .<OUT name>.splintcad-<pid>-<random>
_HELD_SIGNALS = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    Writers that only take a file name (OCCT's STEP writer, build123d's Mesher)
    write to the yielded path. On any exception the temporary file is removed
    and ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        if not tmp_path.is_file() or tmp_path.stat().st_size == 0:
            raise OSError(f"{path}: writer produced no output")
        # mkstemp creates 0600 files; give the result the usual umask permissions.
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, path)
    finally:
        tmp_path.unlink(missing_ok=True)


def atomic_write(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_with(path: str | os.PathLike, writer: Callable[[Path], object]) -> Path:
    """Call ``writer(tmp_path)`` and move the result onto ``path`` atomically."""
    with atomic_path(path) as tmp:
        writer(tmp)
    return Path(path)


def jsonable(value: Any) -> Any:
    """``value`` with numpy arrays and scalars made plain and NaN/inf made ``None`` (valid JSON)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def to_json(value: Any, **kwargs: Any) -> str:
    """Strict JSON text of ``value`` (:func:`jsonable` first: never ``NaN``)."""
    return json.dumps(jsonable(value), allow_nan=False, **kwargs)


def sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_manifest(folder: str | os.PathLike) -> dict[str, str] | None:
    """``{relative file name: sha256}`` of a published build, or None when ``folder`` has no valid manifest."""
    try:
        data = json.loads((Path(folder) / MANIFEST).read_text())
        files = data["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return dict(files) if isinstance(files, dict) else None


def is_complete(folder: str | os.PathLike) -> bool:
    """True when ``folder`` holds a manifest and every file it lists with the listed hash."""
    files = read_manifest(folder)
    if files is None:
        return False
    folder = Path(folder)
    return all((folder / name).is_file() and sha256(folder / name) == digest for name, digest in files.items())


@contextlib.contextmanager
def held_signals() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP for the block (delivered after it), in the main thread."""
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD_SIGNALS)
    except (AttributeError, OSError, ValueError):  # not POSIX
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 RENAME_EXCHANGE); False when not supported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EXDEV, errno.EBUSY, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _cwd() -> Path | None:
    try:
        return Path.cwd()
    except OSError:
        return None


def _carry_over(out: Path, staging: Path, names: set[str]) -> bool:
    """Hard-link the entries ``names`` of ``out`` (the user's own files) into ``staging``; False if that fails."""
    try:
        for name in sorted(names):
            src, dst = out / name, staging / name
            if src.is_dir() and not src.is_symlink():
                shutil.copytree(src, dst, symlinks=True, copy_function=os.link)
            elif src.is_symlink():
                os.symlink(os.readlink(src), dst)
            else:
                os.link(src, dst)
    except OSError:
        return False
    return True


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class OutputFolder:
    """A build's output folder, written as a whole or not at all.

    Use::

        out = OutputFolder("out/wrist")
        out.check(["lattice.obj", ...])     # before any heavy work: OutputError if it cannot be written
        with out:                            # makes the staging folder; removed on any error
            write(out.path("lattice.obj"))   # every file goes into the staging folder
            stale = out.stale(names)         # an older build's files this one does not write
            out.publish()                    # one step; manifest last

    Nothing in ``OUT`` changes before :meth:`publish`.
    """

    def __init__(self, outdir: str | os.PathLike):
        self.out = Path(os.path.realpath(outdir))
        self.staging: Path | None = None
        self.published = False  # set inside the publish step, before held signals are delivered
        self._made_parents: list[Path] = []

    # ------------------------------------------------------------------ checks
    def check(self, names: Iterable[str] = KNOWN_OUTPUTS) -> None:
        """Raise :class:`OutputError` unless the folder can take a build writing ``names``.

        ``OUT`` must be a folder or absent, its parent writable (tried by
        making and removing a staging folder), and no output name in it a
        folder. Staging folders left by killed builds (their process gone) are
        removed.
        """
        out = self.out
        if out.exists() and not out.is_dir():
            raise OutputError(out, "is a file, not a folder; give an output folder (-o)")
        for name in names:
            if (out / name).is_dir() and not (out / name).is_symlink():
                raise OutputError(out / name, "is a folder, but the build writes a file of that name there; "
                                              "move it away or choose another output folder")
        parent = out.parent
        while not parent.exists():
            parent = parent.parent
        if not parent.is_dir():
            raise OutputError(parent, "is a file, so the output folder cannot be made in it")
        self.remove_leftovers()
        try:
            probe = self._make_staging()
        except PermissionError:
            raise OutputError(out, f"cannot be written: no permission to create files in "
                                   f"{out if out.is_dir() else out.parent}") from None
        except OSError as exc:
            raise OutputError(out, f"cannot be written ({exc.strerror or exc})") from None
        shutil.rmtree(probe, ignore_errors=True)
        self._remove_made_parents()

    def remove_leftovers(self, pid: int | None = None) -> None:
        """Remove the staging folders of builds into ``OUT`` whose process is gone (or of process ``pid``)."""
        prefix = f".{self.out.name}{_STAGING}"
        for home in (self.out.parent, self.out):
            if not home.is_dir():
                continue
            for entry in home.iterdir():
                if not entry.name.startswith(prefix) or not entry.is_dir():
                    continue
                try:
                    owner = int(entry.name[len(prefix):].split("-")[0])
                except ValueError:
                    continue
                if owner == pid or (pid is None and not _pid_alive(owner)):
                    shutil.rmtree(entry, ignore_errors=True)

    def _make_staging(self) -> Path:
        """A new staging folder beside ``OUT``; inside ``OUT`` when only ``OUT`` itself may be written."""
        missing = []
        p = self.out.parent
        while not p.exists():
            missing.append(p)
            p = p.parent
        for p in reversed(missing):
            p.mkdir()
            self._made_parents.append(p)
        prefix = f".{self.out.name}{_STAGING}{os.getpid()}-"
        try:
            staging = Path(tempfile.mkdtemp(prefix=prefix, dir=self.out.parent))
        except PermissionError:
            if not (self.out.is_dir() and os.access(self.out, os.W_OK | os.X_OK)):
                raise
            staging = Path(tempfile.mkdtemp(prefix=prefix, dir=self.out))
        return staging

    def _remove_made_parents(self) -> None:
        for p in reversed(self._made_parents):
            with contextlib.suppress(OSError):
                p.rmdir()  # only when still empty
        self._made_parents.clear()

    # ------------------------------------------------------------------ staging
    def __enter__(self) -> "OutputFolder":
        with held_signals():
            self.remove_leftovers()
            try:
                self.staging = self._make_staging()
            except OSError as exc:
                raise OutputError(self.out, f"cannot be written ({exc.strerror or exc})") from None
        return self

    def __exit__(self, *exc: Any) -> None:
        with held_signals():
            if self.staging is not None:
                shutil.rmtree(self.staging, ignore_errors=True)
                self.staging = None
            if exc[0] is not None:
                self._remove_made_parents()
            self._made_parents.clear()

    def path(self, name: str) -> Path:
        """Where to write output ``name`` (a path in the staging folder)."""
        if self.staging is None:
            raise RuntimeError("OutputFolder.path outside its with block")
        return self.staging / name

    def written(self) -> list[str]:
        """Relative names of the files staged so far, sorted."""
        assert self.staging is not None
        return sorted(str(p.relative_to(self.staging)) for p in self.staging.rglob("*")
                      if p.is_file() and p.name != MANIFEST)

    def old_build_files(self) -> set[str]:
        """Files in ``OUT`` that an older build wrote: its manifest's, or (an older splintcad without
        manifests) the known output names when its ``report.json`` is splintcad's."""
        files = read_manifest(self.out)
        if files is not None:
            return set(files) | {MANIFEST}
        try:
            report = json.loads((self.out / "report.json").read_text())
        except (OSError, ValueError):
            return set()
        if not isinstance(report, dict) or "splintcad" not in report:
            return set()
        listed = report.get("outputs") if isinstance(report.get("outputs"), list) else []
        return {n for n in [*KNOWN_OUTPUTS, *listed] if isinstance(n, str) and (self.out / n).is_file()}

    def stale(self, names: Iterable[str]) -> list[str]:
        """An older build's files in ``OUT`` that a build writing ``names`` does not write (they are removed)."""
        return sorted(self.old_build_files() - set(names) - {MANIFEST})

    # ------------------------------------------------------------------ publish
    def publish(self) -> list[str]:
        """Write the manifest and move the staged files into ``OUT`` in one step; returns the file names."""
        assert self.staging is not None
        staging = self.staging
        names = self.written()
        manifest = {"format": 1, "files": {n: sha256(staging / n) for n in names}}
        mode = 0o777 & ~_umask()
        with held_signals():
            (staging / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
            for p in [staging, *staging.rglob("*")]:
                if p.is_dir():
                    os.chmod(p, mode)
            old = self.old_build_files() if self.out.is_dir() else set()
            entries = set(os.listdir(self.out)) - {staging.name} if self.out.is_dir() else set()
            foreign = {e for e in entries - old if e not in {n.split("/")[0] for n in names}}
            if staging.parent == self.out:  # OUT's parent is read-only: the staging folder is inside OUT
                self._publish_file_by_file(staging, names, old, set())
                shutil.rmtree(staging, ignore_errors=True)
            elif not self.out.exists():
                os.rename(staging, self.out)
            elif not entries and self._rename_onto_empty(staging):
                pass
            elif (cwd := _cwd()) is not None and not _inside(cwd, self.out) and _carry_over(self.out, staging, foreign) \
                    and _exchange(staging, self.out):
                shutil.rmtree(staging, ignore_errors=True)  # the older build, now at the staging path
            else:
                self._publish_file_by_file(staging, names, old, foreign)
                shutil.rmtree(staging, ignore_errors=True)
            self.staging = None
            self.published = True
        return names

    def _rename_onto_empty(self, staging: Path) -> bool:
        try:
            os.rename(staging, self.out)  # rename(2) replaces an empty folder
            return True
        except OSError:
            return False

    def _publish_file_by_file(self, staging: Path, names: list[str], old: set[str], foreign: set[str]) -> None:
        for name in foreign:  # links carried over for an exchange that did not happen
            p = staging / name
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
        (self.out / MANIFEST).unlink(missing_ok=True)  # OUT is not a complete build until the end
        for name in names:
            target = self.out / name
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(staging / name, target)
        for name in sorted(old - set(names) - {MANIFEST}):
            (self.out / name).unlink(missing_ok=True)
        os.replace(staging / MANIFEST, self.out / MANIFEST)


MESH_SUFFIXES = (".stl", ".obj", ".ply")


def check_mesh_file(path: str | os.PathLike) -> Path:
    """Raise :class:`InputError` naming ``path`` unless it looks like a readable STL/OBJ/PLY mesh.

    Checks the cheap facts before a mesh reader sees the file, so the message
    says what is wrong (missing, a folder, empty, unreadable, a truncated
    binary STL, binary bytes in a text format) instead of a reader's internal error.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a folder; give a mesh file (STL, OBJ or PLY)")
    if not path.exists():
        raise InputError(path, "no such file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(path, f"unsupported format {path.suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}")
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
        size = path.stat().st_size
    except PermissionError:
        raise InputError(path, "cannot be read (permission denied)") from None
    except OSError as exc:
        raise InputError(path, f"cannot be read ({exc.strerror or exc})") from None
    if size == 0:
        raise InputError(path, "is empty")
    if suffix == ".stl":
        if size >= 84:
            count = int.from_bytes(head[80:84], "little")
            if 84 + 50 * count == size:
                return path
        if head.lstrip()[:5].lower() == b"solid" and _is_text(head):
            return path
        if size >= 84:
            count = int.from_bytes(head[80:84], "little")
            raise InputError(path, f"is not a valid STL: as binary STL its header announces {count} triangles "
                                   f"({84 + 50 * count} bytes) but the file has {size} bytes (truncated or "
                                   f"not an STL), and it is not ASCII STL ('solid ...')")
        raise InputError(path, f"is not a valid STL: {size} bytes, shorter than a binary STL header (84 bytes)")
    if suffix == ".ply":
        if not head.startswith(b"ply"):
            raise InputError(path, "is not a PLY file (it does not start with 'ply')")
        return path
    if not _is_text(head):
        raise InputError(path, "is not a text OBJ file (it holds binary bytes)")
    return path


def _is_text(data: bytes) -> bool:
    """True when ``data`` (a file's start) decodes as UTF-8 text without control bytes other than whitespace."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(data) - 4:  # a character cut by the end of the block is fine
            return False
        text = data[:exc.start].decode("utf-8")
    return not any(ord(c) < 32 and c not in "\t\n\r\f\v" for c in text)
