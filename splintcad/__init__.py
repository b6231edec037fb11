"""splintcad: turn a 3D limb scan into a print-ready lattice splint.

The front door::

    import splintcad as sc

    result = sc.build("scan.stl", "out/", sc.DesignParams(spacing_mm=12))
    result.splint.parts          # build123d Parts "top" and "bottom"
    result.report["lattice"]     # the measures of the final lattice
    result.outputs               # file name -> path of everything written

``sc.build("example", ...)`` builds the built-in synthetic forearm with hand. The stages
live in subpackages: :mod:`splintcad.mesh` (scan to draft lattice),
:mod:`splintcad.lattice` (lattice data, measures, optimiser),
:mod:`splintcad.brep` (the OpenCascade solid), :mod:`splintcad.parts`
(holders, split, the finished splint) and :mod:`splintcad.export`.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

from .errors import InputError, SplintError, StageError  # noqa: E402
from .params import DesignParams, Plane  # noqa: E402

# Names whose modules import the CAD stack (OCP, build123d, cadquery) load on
# first use: importing splintcad.pipeline took 9.4-11.6 s on this 2-core machine
# under load against 2.2-2.4 s for splintcad.lattice.measure, and `splintcad
# --help`, `splintcad measure` or `import splintcad` should not pay for it.
_LAZY = {
    "build": "pipeline",
    "BuildResult": "pipeline",
    "draft_lattice": "pipeline",
    "EXAMPLE": "pipeline",
    "Lattice": "lattice.lattice",
    "read_lattice": "lattice.lattice",
    "write_lattice": "lattice.lattice",
    "measure": "lattice.measure",
    "optimize": "lattice.optimize",
    "build_solid": "brep.solid",
    "mesh_union": "brep.mesh_check",
    "Splint": "parts.splint",
    "make_splint": "parts.splint",
}

__all__ = ["__version__", "DesignParams", "InputError", "Plane", "SplintError", "StageError", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'splintcad' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
