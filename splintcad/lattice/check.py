"""A lattice file checked before the optimiser or the measures see it."""

from __future__ import annotations

import math
import os

import numpy as np

from ..errors import InputError
from ..io import check_mesh_file
from .lattice import Lattice, read_lattice, unique_edges


def read_lattice_file(path: str | os.PathLike, bar_radius_mm: float, need_interior: bool = False) -> Lattice:
    """A lattice read from ``path`` (:func:`splintcad.lattice.read_lattice`) and checked to be one:
    finite coordinates, no zero-area (collinear) triangle, every edge in at most two triangles, rims
    that are simple loops. Raises :class:`InputError` naming the file and the problem."""
    path = check_mesh_file(path)
    if not (isinstance(bar_radius_mm, (int, float)) and math.isfinite(bar_radius_mm) and bar_radius_mm > 0):
        raise InputError(path, f"bar radius must be a positive number of mm, got {bar_radius_mm!r}")
    lattice = read_lattice(path, float(bar_radius_mm))
    v, f = np.asarray(lattice.vertices, float), np.asarray(lattice.faces)
    if not np.isfinite(v).all():
        raise InputError(path, "has non-finite vertex coordinates")
    scale = float(np.ptp(v, axis=0).max()) if len(v) else 0.0
    p = v[f]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    flat = int(np.count_nonzero(area <= 1e-9 * max(scale, 1e-12) ** 2))
    if flat:
        raise InputError(path, f"{flat} of {len(f)} triangles have no area (collinear or repeated vertices); "
                               f"a lattice needs proper triangles")
    edges = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, uses = unique_edges(edges, return_counts=True)
    if (uses > 2).any():
        raise InputError(path, f"{int((uses > 2).sum())} edges are shared by more than two triangles; a lattice "
                               f"must be a manifold surface")
    try:
        loops = lattice.boundary_loops
    except ValueError as exc:
        raise InputError(path, f"its rim is not a set of simple loops ({exc})") from None
    on_rim = len(np.unique(np.concatenate(loops))) if len(loops) else 0
    if need_interior and on_rim >= len(v):
        raise InputError(path, f"all {len(v)} nodes are on the rim; the optimiser needs a lattice with "
                               f"interior nodes (a remeshed surface patch)")
    return lattice
