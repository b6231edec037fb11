"""The command line's lattice commands (``measure``, ``analyse``, ``optimize``, ``example``).

Kept apart from :mod:`splintcad.cli` because they import trimesh and scipy,
which ``splintcad --version`` and ``--help`` do without. Each returns the exit code.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from .analysis.summary import analyse_lattice, text_report
from .io import atomic_path, to_json
from .lattice.check import read_lattice_file
from .lattice.lattice import write_lattice
from .lattice.measure import measure
from .lattice.optimize import optimize
from .synthetic import example


def measure_lattice(path: Path, bar_radius_mm: float, as_json: bool) -> int:
    """Print the measures of the lattice OBJ at ``path`` (a table, or JSON)."""
    m = measure(read_lattice_file(path, bar_radius_mm), bar_radius_mm)
    if as_json:
        print(to_json(m.as_dict(), indent=2))
    else:
        width = max(map(len, m.as_dict()))
        for key, value in m.as_dict().items():
            print(f"{key:<{width}}  {value:.4g}" if isinstance(value, float) else f"{key:<{width}}  {value}")
    return 0


def analyse_lattice_file(path: Path, bar_radius_mm: float, as_json: bool) -> int:
    """Print the strength and ventilation of the lattice OBJ at ``path``."""
    strength, vent, facts = analyse_lattice(read_lattice_file(path, bar_radius_mm), bar_radius_mm)
    print(to_json(facts, indent=2) if as_json else text_report(str(path), strength, vent))
    return 0


def optimize_draft(path: Path, output: Path, bar_radius_mm: float, mode: str) -> int:
    """Optimise the draft lattice OBJ at ``path`` into ``output``, printing the measures before and after."""
    draft = read_lattice_file(path, bar_radius_mm, need_interior=True)
    # Keep the draft's own triangles as the surface of the result, so the
    # measures of the output report its distance from the draft.
    draft = replace(draft, surface=draft.support)
    result = optimize(draft, mode=mode)
    print(f"before: {measure(draft).summary()}")
    print(f"after:  {measure(result.lattice).summary()}")
    print(f"{mode} mode, {result.steps} steps, stopped by {result.stop_reason}, "
          f"{result.ears_dropped} ear tips dropped, "
          f"max distance from the draft {measure(result.lattice).surface_distance_max_mm:.2g} mm")
    write_lattice(result.lattice, output)
    print(f"wrote {output}")
    return 0


def write_example(output: Path, seed: int) -> int:
    """Write the built-in example scan (a synthetic forearm with hand) to ``output`` (STL, OBJ or PLY)."""
    mesh = example(seed=seed)
    with atomic_path(output) as tmp:
        mesh.export(tmp)
    print(f"wrote {output}: synthetic forearm with hand, {len(mesh.vertices)} vertices, mm")
    return 0
