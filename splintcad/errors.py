"""Errors that name the input and the problem."""

from __future__ import annotations

import os
from pathlib import Path


class SplintError(Exception):
    """Base class of splintcad's own errors."""


class InputError(SplintError, ValueError):
    """A bad input file: the message names the file and what is wrong with it."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class StageError(SplintError, RuntimeError):
    """A pipeline stage could not produce a valid result from its input."""
