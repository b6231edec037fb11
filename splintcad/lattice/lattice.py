"""The lattice: a triangle mesh whose edges become bars, and the surface it lies on.

Every stage after remeshing passes a :class:`Lattice`. It is a frozen value:
stages that move vertices return a new one (``lattice.with_vertices(...)``).
Derived data (edges, boundary loops) is computed on first use and cached.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import igl
import numpy as np
import trimesh

from ..errors import InputError
from ..io import atomic_write


def unique_edges(edges: np.ndarray, return_inverse: bool = False, return_counts: bool = False):
    """``np.unique(edges, axis=0, ...)`` for (k, 2) non-negative integer rows, same order and results.

    Each row is packed into one int64 key (first column most significant), so
    the 1-D unique is used: about 20x faster than ``axis=0`` on large meshes.
    """
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    width = int(edges[:, 1].max()) + 1 if len(edges) else 1
    out = np.unique(edges[:, 0] * width + edges[:, 1], return_inverse=return_inverse, return_counts=return_counts)
    keys = out[0] if isinstance(out, tuple) else out
    rows = np.column_stack([keys // width, keys % width])
    return (rows, *out[1:]) if isinstance(out, tuple) else rows


@dataclass(frozen=True, eq=False)
class Surface:
    """A triangle surface in mm: the patch a lattice must stay on."""

    vertices: np.ndarray  # (n, 3) float64, mm
    faces: np.ndarray  # (m, 3) int64

    @cached_property
    def mesh(self) -> trimesh.Trimesh:
        """The surface as a trimesh (not processed: vertex order is kept)."""
        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @cached_property
    def _tree(self) -> tuple:
        """libigl's AABB tree of the surface with the arrays it was built on, made once (a build
        measures the same patch's lattices several times)."""
        vertices = np.ascontiguousarray(self.vertices, float)
        faces = np.ascontiguousarray(self.faces, np.int64)
        tree = igl.AABB()
        tree.init(vertices, faces)
        return tree, vertices, faces

    @cached_property
    def boundary_loops(self) -> tuple[np.ndarray, ...]:
        """The surface's rim loops (:attr:`Lattice.boundary_loops` of its triangles), made once: the
        optimiser and the rim band both follow the cut curves of the same patch."""
        loops = Lattice(self.vertices, self.faces).boundary_loops
        for loop in loops:
            loop.flags.writeable = False
        return loops

    def __getstate__(self) -> dict:
        # The tree, the trimesh and the loops are caches: rebuilt on demand after unpickling.
        return {k: v for k, v in self.__dict__.items() if k not in ("_tree", "mesh", "boundary_loops")}

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(unsigned distance mm, index of the closest face, closest point on it mm) of each point
        (libigl's AABB tree: exact)."""
        points = np.asarray(points, float).reshape(-1, 3)
        if len(points) == 0:
            return np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
        tree, vertices, faces = self._tree
        sq, face, nearest = tree.squared_distance(vertices, faces, points)
        return np.sqrt(sq), np.asarray(face, np.int64).reshape(-1), np.asarray(nearest, float).reshape(-1, 3)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance in mm from each point to the surface (libigl's AABB tree: exact)."""
        return self.closest(points)[0]


@dataclass(frozen=True, eq=False)
class Lattice:
    """A triangle lattice: vertices become nodes, edges become bars.

    Attributes:
        vertices: (n, 3) node positions, mm.
        faces: (m, 3) vertex indices per triangle, consistently wound so normals
            point away from the limb.
        bar_radius_mm: radius of the bars (and default node spheres), mm.
        surface: the surface the node positions are meant to lie on (the trimmed
            offset skin); ``None`` when the lattice was read from a file, in which
            case the lattice's own triangles are its surface.
    """

    vertices: np.ndarray
    faces: np.ndarray
    bar_radius_mm: float = 2.0
    surface: Surface | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        # Copy: freezing below must not lock the caller's own arrays.
        v = np.array(self.vertices, dtype=np.float64, order="C", copy=True)
        f = np.array(self.faces, dtype=np.int64, order="C", copy=True)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must be (n, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces must be (m, 3) triangles, got {f.shape}")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("faces index vertices that do not exist")
        if not self.bar_radius_mm > 0:
            raise ValueError(f"bar_radius_mm must be > 0, got {self.bar_radius_mm}")
        v.flags.writeable = False
        f.flags.writeable = False
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    # -- derived topology -------------------------------------------------
    @cached_property
    def edges(self) -> np.ndarray:
        """(k, 2) unique undirected edges, each sorted (i < j), in sorted order."""
        e = np.sort(self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        return unique_edges(e)

    @cached_property
    def edge_lengths(self) -> np.ndarray:
        """(k,) length of every edge, mm."""
        d = self.vertices[self.edges[:, 1]] - self.vertices[self.edges[:, 0]]
        return np.linalg.norm(d, axis=1)

    @cached_property
    def boundary_edges(self) -> np.ndarray:
        """(b, 2) directed edges used by exactly one face (the open rims)."""
        directed = self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        key = np.sort(directed, axis=1)
        _, inverse, counts = unique_edges(key, return_inverse=True, return_counts=True)
        return directed[counts[inverse] == 1]

    @cached_property
    def boundary_loops(self) -> tuple[np.ndarray, ...]:
        """Closed rim loops as vertex-index arrays, longest first.

        Each loop follows the faces' winding. Raises ``ValueError`` on a rim
        that is not a simple loop (a non-manifold vertex on the boundary).
        """
        be = self.boundary_edges
        if len(be) == 0:
            return ()
        try:
            loops = edge_loops(be)
        except ValueError:
            raise ValueError("boundary is not a set of simple loops (non-manifold rim vertex)") from None
        loops.sort(key=lambda a: (-len(a), int(a.min())))
        return tuple(loops)

    @cached_property
    def boundary_vertices(self) -> np.ndarray:
        """Sorted indices of vertices on a rim."""
        return np.unique(self.boundary_edges)

    @cached_property
    def mesh(self) -> trimesh.Trimesh:
        """The lattice as a trimesh (not processed: vertex order is kept)."""
        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @property
    def support(self) -> Surface:
        """The surface node positions should lie on: ``surface`` or the lattice itself."""
        return self.surface if self.surface is not None else Surface(self.vertices, self.faces)

    def with_vertices(self, vertices: np.ndarray) -> "Lattice":
        """The same lattice (faces, radius, surface) with moved vertices."""
        return replace(self, vertices=vertices)

    def with_faces(self, vertices: np.ndarray, faces: np.ndarray) -> "Lattice":
        """The same radius and surface with new vertices and connectivity."""
        return replace(self, vertices=vertices, faces=faces)


def edge_loops(directed: np.ndarray) -> list[np.ndarray]:
    """The closed loops formed by directed edges ``(a, b)``, as vertex-index arrays.

    Each loop follows its edges, starting at its smallest vertex; chains that
    do not close are left out. Raises ``ValueError`` when a vertex starts two
    edges (the edges are not simple loops).
    """
    nxt = dict(zip(directed[:, 0].tolist(), directed[:, 1].tolist()))
    if len(nxt) != len(directed):
        raise ValueError("edges do not form simple loops: a vertex starts two of them")
    loops, seen = [], set()
    # A walk over the loops' vertices: loops (rims, cracks) are short.
    for start in sorted(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if v == start:
            loops.append(np.array(loop, dtype=np.int64))
    return loops


def read_lattice(path: str | os.PathLike, bar_radius_mm: float = 2.0) -> Lattice:
    """Read a triangle lattice from OBJ/STL/PLY (mm) keeping vertex order.

    Quads or polygons are split into triangles. Raises :class:`InputError`
    naming the file when it is missing, unreadable or holds no triangles.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    try:
        mesh = trimesh.load(path, force="mesh", process=False, maintain_order=True)
    except Exception as exc:  # trimesh raises many types for bad files
        raise InputError(path, f"cannot be read as a mesh ({exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(path, "holds no triangles")
    # Meshmixer/Meshlab exports may carry unused vertices; drop them so every
    # node of the lattice is a bar end.
    used = np.unique(mesh.faces)
    remap = np.full(len(mesh.vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return Lattice(np.asarray(mesh.vertices)[used], remap[mesh.faces], bar_radius_mm)


def write_lattice(lattice: Lattice, path: str | os.PathLike) -> Path:
    """Write the lattice as OBJ (vertices and triangles only), atomically."""
    buf = io.StringIO()
    buf.write(f"# splintcad lattice: {len(lattice.vertices)} vertices, {len(lattice.faces)} faces, "
              f"bar radius {lattice.bar_radius_mm:g} mm\n")
    np.savetxt(buf, lattice.vertices, fmt="v %.6f %.6f %.6f")
    np.savetxt(buf, lattice.faces + 1, fmt="f %d %d %d")
    return atomic_write(path, buf.getvalue().encode())
