"""Signals and the time budget of a build.

Inside :func:`build_guard` SIGINT, SIGTERM and SIGHUP raise
:class:`splintcad.errors.Interrupted` (a ``KeyboardInterrupt``) in the main
thread, so ``finally`` blocks run: worker pools are ended (:func:`aborting`
tells them to terminate their children instead of waiting) and staging folders
removed. A budget (``max_seconds``) raises :class:`splintcad.errors.OutOfTime`
through SIGALRM in the middle of a stage, and :func:`checkpoint` between
stages. Signal handlers run between Python bytecodes, so a long call into OCCT
or MeshLab finishes first; :func:`run_bounded` (the command line's
``--max-seconds``) runs the build in a child process and kills it when it
overruns its budget inside such a call.
"""

from __future__ import annotations

import contextlib
import io
import os
import pickle
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from .errors import Interrupted, OutOfTime

_aborting = threading.Event()
_deadline: list[float] = []  # monotonic deadlines of the active guards, innermost last
_received: list[int] = []  # signals received under a guard (their exception may have been swallowed)


def aborting() -> bool:
    """True once a signal or the budget has stopped the build (until the guard ends)."""
    return _aborting.is_set()


def checkpoint() -> None:
    """Raise :class:`Interrupted` if a signal came (its exception can be lost when it lands in code
    that swallows exceptions, such as an at-fork or ``__del__`` hook) or :class:`OutOfTime` when the
    innermost build's budget has run out. Called between stages and before each output file."""
    if _received:
        raise Interrupted(_received[0])
    if _deadline and time.monotonic() > _deadline[-1]:
        _aborting.set()
        raise OutOfTime()


def _on_signal(signum: int, _frame) -> None:
    _aborting.set()
    _received.append(signum)
    raise Interrupted(signum)


def _on_alarm(_signum: int, _frame) -> None:
    _aborting.set()
    raise OutOfTime()


@contextlib.contextmanager
def build_guard(max_seconds: float | None = None) -> Iterator[None]:
    """Signals end the build cleanly, and it stops after ``max_seconds`` (None: no limit).

    Handlers are installed only in the main thread and only over the default
    ones (a host application's own handlers are left alone); elsewhere the
    budget is checked between stages only.
    """
    if max_seconds is not None and not max_seconds > 0:
        raise ValueError(f"max_seconds must be > 0, got {max_seconds}")
    main = threading.current_thread() is threading.main_thread()
    previous: dict[int, object] = {}
    if main:
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            current = signal.getsignal(signum)
            if current in (signal.SIG_DFL, signal.default_int_handler):
                previous[signum] = signal.signal(signum, _on_signal)
    alarm = main and max_seconds is not None and signal.getsignal(signal.SIGALRM) in (signal.SIG_DFL, None)
    if max_seconds is not None:
        _deadline.append(time.monotonic() + max_seconds)
    if alarm:
        previous[signal.SIGALRM] = signal.signal(signal.SIGALRM, _on_alarm)
        signal.setitimer(signal.ITIMER_REAL, max_seconds)
    try:
        yield
    finally:
        if alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
        if max_seconds is not None:
            _deadline.pop()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if not _deadline:
            _aborting.clear()
        if main:
            _received.clear()


def worker_init() -> None:
    """Run first in every worker process: die with the parent, leave signals to the parent.

    A forked worker inherits the parent's handlers: SIGINT (a terminal's Ctrl-C
    reaches the whole process group) is ignored, the parent ends the pool;
    SIGTERM ends the worker at once; on Linux the worker gets SIGKILL when its
    parent dies, even by SIGKILL.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    signal.signal(signal.SIGALRM, signal.SIG_IGN)
    signal.setitimer(signal.ITIMER_REAL, 0)
    _aborting.clear()
    _deadline.clear()
    _received.clear()
    die_with_parent()


def die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (even by SIGKILL); elsewhere nothing."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def hard_grace(max_seconds: float) -> float:
    """Seconds a build may run past its budget before :func:`run_bounded` kills it (the soft budget,
    noticed between Python steps, usually ends it well within that)."""
    return min(max(2.0, 0.05 * max_seconds), 30.0)


def overrun_message(max_seconds: float, option: str, elapsed_s: float | None = None) -> str:
    """What a build killed by :func:`run_bounded` tells the user (``option`` names the budget's setting)."""
    after = f" after {elapsed_s:.0f} s" if elapsed_s is not None else ""
    return (f"the build ran past its time budget of {max_seconds:g} s ({option}) inside a step that cannot be "
            f"interrupted and was stopped{after}; nothing was written: raise the budget")


@dataclass(frozen=True)
class Bounded:
    """What :func:`run_bounded` got: the function's value (None when it did not return one), the
    child's exit code (negative: killed by that signal), and whether the hard limit killed it."""

    value: Any
    exit_code: int
    killed: bool


def _capture_streams() -> dict[str, io.StringIO]:
    """In a forked child: replace ``sys.stdout``/``sys.stderr`` that are not backed by a file
    descriptor (a caller's ``redirect_stdout``, pytest's capture) by buffers sent back to the parent."""
    captured = {}
    for name in ("stdout", "stderr"):
        try:
            getattr(sys, name).fileno()
        except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
            captured[name] = io.StringIO()
            setattr(sys, name, captured[name])
    return captured


def run_bounded(run: Callable[[], Any], max_seconds: float) -> Bounded:
    """Run ``run()`` in a forked child; kill it ``hard_grace`` after ``max_seconds``.

    The child gets its own process group, so the kill also ends its workers
    and any tool it started (ccx, prusa-slicer); it dies with this process,
    and SIGINT, SIGTERM and SIGHUP reaching this process are passed on to it,
    so it ends cleanly as it would without a child. ``run()``'s value comes
    back pickled, with what it printed to in-memory ``sys.stdout``/``sys.stderr``
    (real file descriptors are shared). Where ``fork`` is missing, or off the main thread (forking a
    threaded host such as a Dask worker risks its locks), ``run()`` runs here
    and the budget stays soft.
    """
    if not hasattr(os, "fork") or threading.current_thread() is not threading.main_thread():
        return Bounded(run(), 0, False)
    fd, result_path = tempfile.mkstemp(prefix="splintcad-result-", suffix=".pickle")
    os.close(fd)
    sys.stdout.flush(), sys.stderr.flush()
    pid = os.fork()
    if pid == 0:  # the child: run, then leave without running the parent's atexit hooks
        code = 1
        try:
            os.setpgid(0, 0)
            die_with_parent()
            captured = _capture_streams()
            value = run()
            with open(result_path, "wb") as f:
                pickle.dump((value, {name: buf.getvalue() for name, buf in captured.items()}), f)
            code = value if isinstance(value, int) and not isinstance(value, bool) else 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # noqa: BLE001 - run() reports its own errors; this is the last resort
            import traceback

            traceback.print_exc()
        finally:
            with contextlib.suppress(Exception):
                sys.stdout.flush(), sys.stderr.flush()
            os._exit(code)
    with contextlib.suppress(OSError):
        os.setpgid(pid, pid)  # also here, so no signal can reach the group before the child made it

    def forward(signum: int, _frame) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signum)

    previous = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    killed = False
    try:
        deadline = time.monotonic() + max_seconds + hard_grace(max_seconds)
        status = None
        while status is None:
            done, status_word = os.waitpid(pid, os.WNOHANG)
            if done:
                status = status_word
            elif time.monotonic() > deadline:
                killed = True
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(pid, signal.SIGKILL)
                _, status = os.waitpid(pid, 0)
            else:
                time.sleep(0.05)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pid, signal.SIGKILL)  # anything of the child's still running (its workers die with it)
        value, texts = None, {}
        with contextlib.suppress(OSError, EOFError, pickle.UnpicklingError):
            with open(result_path, "rb") as f:
                value, texts = pickle.load(f)
        for name, text in texts.items():  # what the child printed to this process's in-memory streams
            getattr(sys, name).write(text)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        with contextlib.suppress(OSError):
            os.unlink(result_path)
    return Bounded(value, os.waitstatus_to_exitcode(status), killed)
