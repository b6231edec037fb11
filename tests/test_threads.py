"""splintcad.threads: jobs side by side give their results in order, errors reach the caller."""

from __future__ import annotations

import threading

import pytest

from splintcad.threads import run_all, threads


def test_results_in_order_and_helper_threads_with_two(monkeypatch):
    monkeypatch.setenv("SPLINTCAD_WORKERS", "2")
    names = run_all([lambda i=i: (i, threading.current_thread().name) for i in range(3)])
    assert [i for i, _ in names] == [0, 1, 2]
    here = threading.current_thread().name
    assert names[0][1] == names[2][1] == here and names[1][1].startswith("splintcad")  # jobs 0, 2 here


def test_one_worker_runs_everything_here(monkeypatch):
    monkeypatch.setenv("SPLINTCAD_WORKERS", "1")
    assert threads() == 1
    here = threading.current_thread().name
    assert run_all([lambda: threading.current_thread().name] * 2) == [here, here]


def test_a_failing_job_fails_the_call_after_all_ended(monkeypatch):
    monkeypatch.setenv("SPLINTCAD_WORKERS", "2")
    ended = []

    def slow():
        threading.Event().wait(0.2)
        ended.append(True)

    def fail():
        raise ValueError("job failed")

    with pytest.raises(ValueError, match="job failed"):
        run_all([fail, slow])
    assert ended == [True]
