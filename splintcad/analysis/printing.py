"""Printing the parts: orientation, bed fit, print time, filament, mass and cost.

Orientation per part: the candidates are the split face on the bed (the
part's side of the split plane down) and the six directions along the
part's principal axes; each is scored by its **overhang area fraction**, the
share of the part's surface area whose outward normal points downwards
within 45 deg of straight down (it needs support), not counting the faces
resting on the bed (within 0.3 mm of it). A candidate standing taller than
its footprint is wide is not considered (a half-tube on one rim wobbles).
The split face stays on the bed unless another candidate that fits the bed
lowers the overhang fraction by more than 0.05 (five points of the surface).

Bed fit: the oriented part's footprint is its smallest-area bounding
rectangle on the bed (turned freely about the vertical), checked against the
bed's x/y either way round, and its height against the bed's z.

Print time, filament length and mass: from ``prusa-slicer`` when it is on the
PATH and asked for (the profile ``prusa_pla.ini`` beside this module: PLA,
0.2 mm layers, 100 % infill, no supports, as the paper's 126 g, close to its
bars' own mass, implies; the figures are read from the
G-code's ``; estimated printing time (normal mode)`` and ``; filament used``
comments), else an **estimate**: mass = volume x density (100 % infill, no
support), filament length = volume / (pi (1.75 mm / 2)^2), and time = volume
/ 2.35 mm^3/s, the effective rate of the paper's own print (126 g of PLA at
1.24 g/cm^3 = 101.6 cm^3 in about 12 h on an Ultimaker S5). Cost = mass x
``cost_per_kg`` / 1000.

Lengths mm, volumes mm^3, masses g, times s.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

PROFILE = Path(__file__).with_name("prusa_pla.ini")
OVERHANG_DEG = 45.0
BED_CONTACT_MM = 0.3
BETTER_BY = 0.05
FILAMENT_DIAMETER_MM = 1.75
#: the paper's effective print rate: 126 g / 1.24 g/cm^3 in 12 h, mm^3/s
ESTIMATE_RATE_MM3_S = 126.0 / 1.24 * 1000.0 / (12 * 3600.0)


@dataclass(frozen=True)
class Bed:
    """Printable volume, mm."""

    x_mm: float = 250.0
    y_mm: float = 210.0
    z_mm: float = 210.0

    def as_dict(self) -> dict:
        return {"x_mm": self.x_mm, "y_mm": self.y_mm, "z_mm": self.z_mm}


def overhang_fraction(mesh: trimesh.Trimesh, down: np.ndarray) -> float:
    """Share of the surface area facing down within ``OVERHANG_DEG`` of ``down`` (off the bed)."""
    return _overhang(np.asarray(mesh.vertices), np.asarray(mesh.faces), np.asarray(mesh.face_normals),
                     np.asarray(mesh.area_faces), down)


def _overhang(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, area: np.ndarray,
              down: np.ndarray) -> float:
    """:func:`overhang_fraction` on plain arrays (trimesh hashes its arrays on every cached access)."""
    down = np.asarray(down, float) / np.linalg.norm(down)
    height = -(vertices @ down)
    low = height.min()
    on_bed = (height <= low + BED_CONTACT_MM)[faces].all(axis=1)
    facing = normals @ down > np.cos(np.radians(OVERHANG_DEG))
    return float(area[facing & ~on_bed].sum() / area.sum())


def rotation_down(down: np.ndarray) -> np.ndarray:
    """4x4 rotation taking ``down`` to -Z (the bed below)."""
    return trimesh.geometry.align_vectors(np.asarray(down, float), [0.0, 0.0, -1.0])


def footprint(mesh: trimesh.Trimesh, rotation: np.ndarray) -> tuple[float, float, float]:
    """(length, width, height) of the part turned by ``rotation``: smallest bed rectangle, mm."""
    return _footprint(np.asarray(mesh.convex_hull.vertices), rotation)


def _footprint(hull_vertices: np.ndarray, rotation: np.ndarray) -> tuple[float, float, float]:
    v = trimesh.transform_points(hull_vertices, rotation)
    _, rect = trimesh.bounds.oriented_bounds_2D(v[:, :2])
    length, width = sorted((float(rect[0]), float(rect[1])), reverse=True)
    return length, width, float(np.ptp(v[:, 2]))


def fits(size: tuple[float, float, float], bed: Bed) -> bool:
    bx, by = sorted((bed.x_mm, bed.y_mm), reverse=True)
    return size[0] <= bx and size[1] <= by and size[2] <= bed.z_mm


@dataclass(frozen=True, eq=False)
class Orientation:
    down: np.ndarray
    rotation: np.ndarray
    overhang_fraction: float
    size_mm: tuple[float, float, float]
    fits_bed: bool
    split_face_down: bool

    def as_dict(self) -> dict:
        return {"down": np.round(self.down, 6).tolist(), "split_face_on_bed": self.split_face_down,
                "overhang_fraction": round(self.overhang_fraction, 4),
                "size_mm": [round(s, 2) for s in self.size_mm], "fits_bed": self.fits_bed}


def orient(mesh: trimesh.Trimesh, split_down: np.ndarray | None, bed: Bed = Bed()) -> Orientation:
    """The print orientation of one part (see the module docstring)."""
    centred = mesh.vertices - mesh.vertices.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    candidates = [(d, False) for axis in vt for d in (axis, -axis)]
    if split_down is not None:
        candidates.insert(0, (np.asarray(split_down, float) / np.linalg.norm(split_down), True))
    arrays = (np.asarray(mesh.vertices), np.asarray(mesh.faces), np.asarray(mesh.face_normals),
              np.asarray(mesh.area_faces))
    hull = np.asarray(mesh.convex_hull.vertices)
    scored = []
    for d, is_split in candidates:
        rot = rotation_down(d)
        size = _footprint(hull, rot)
        scored.append(Orientation(d, rot, _overhang(*arrays, d), size, fits(size, bed), is_split))
    steady = [o for o in scored if o.size_mm[2] <= o.size_mm[1]] or scored
    best = min(steady, key=lambda o: (not o.fits_bed, o.overhang_fraction))
    first = scored[0]
    if first.split_face_down and first.fits_bed and first.overhang_fraction <= best.overhang_fraction + BETTER_BY:
        return first
    return best


# --------------------------------------------------------------------------- slicing


def slicer() -> str | None:
    """The ``prusa-slicer`` executable, or None."""
    return shutil.which("prusa-slicer")


_TIME = re.compile(r"(\d+)([dhms])")


def parse_gcode_comments(text: str) -> dict:
    """Print time (s), filament (mm, cm^3, g) from PrusaSlicer's G-code comments."""
    found = {}
    for key, pattern in (("filament_mm", r"^; filament used \[mm\] = ([\d.]+)"),
                         ("filament_cm3", r"^; filament used \[cm3\] = ([\d.]+)"),
                         ("mass_g", r"^; filament used \[g\] = ([\d.]+)"),
                         ("time", r"^; estimated printing time \(normal mode\) = (.+)$")):
        m = re.search(pattern, text, re.MULTILINE)
        if m is None:
            raise ValueError(f"G-code has no {key} comment")
        found[key] = m.group(1).strip()
    unit = {"d": 86400, "h": 3600, "m": 60, "s": 1}
    seconds = sum(int(n) * unit[u] for n, u in _TIME.findall(found["time"]))
    return {"time_s": float(seconds), "filament_mm": float(found["filament_mm"]),
            "filament_cm3": float(found["filament_cm3"]), "mass_g": float(found["mass_g"])}


def slice_part(mesh: trimesh.Trimesh, rotation: np.ndarray, bed: Bed, density_g_cm3: float,
               timeout_s: float = 600.0) -> dict:
    """Slice one oriented part with prusa-slicer; the G-code figures (see parse_gcode_comments)."""
    exe = slicer()
    if exe is None:
        raise FileNotFoundError("prusa-slicer is not on the PATH")
    turned = mesh.copy()
    turned.apply_transform(rotation)
    with tempfile.TemporaryDirectory() as tmp:
        stl, gcode = Path(tmp) / "part.stl", Path(tmp) / "part.gcode"
        turned.export(stl)
        cmd = [exe, "--load", str(PROFILE), "--bed-shape", f"0x0,{bed.x_mm:g}x0,{bed.x_mm:g}x{bed.y_mm:g},0x{bed.y_mm:g}",
               "--max-print-height", f"{bed.z_mm:g}", "--filament-density", f"{density_g_cm3:g}",
               "--center", f"{bed.x_mm / 2:g},{bed.y_mm / 2:g}", "--export-gcode", "-o", str(gcode), str(stl)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
        if proc.returncode != 0 or not gcode.is_file():
            tail = "\n".join(line for line in (proc.stdout + proc.stderr).splitlines() if "[trace]" not in line)[-400:]
            raise RuntimeError(f"prusa-slicer failed (exit {proc.returncode}): {tail}")
        return parse_gcode_comments(gcode.read_text(errors="replace"))


def estimate(volume_mm3: float, density_g_cm3: float) -> dict:
    """Mass, filament and time from the volume (see the module docstring)."""
    return {"time_s": volume_mm3 / ESTIMATE_RATE_MM3_S,
            "filament_mm": volume_mm3 / (np.pi * (FILAMENT_DIAMETER_MM / 2) ** 2),
            "filament_cm3": volume_mm3 / 1000.0, "mass_g": volume_mm3 / 1000.0 * density_g_cm3}


def print_plan(parts: dict[str, trimesh.Trimesh], split_down: dict[str, np.ndarray | None], bed: Bed = Bed(),
               density_g_cm3: float = 1.24, cost_per_kg: float = 20.0, use_slicer: bool = True,
               orientations: dict[str, Orientation] | None = None) -> dict:
    """Orientation, bed fit, time, filament, mass and cost of each part, and their totals.

    ``parts`` maps a part name to its closed mesh (mm); ``split_down`` to the
    direction that puts its split face on the bed (None: no split face);
    ``orientations`` holds the :func:`orient` of parts already oriented (on
    the same bed), e.g. while the others were still being meshed.
    """
    out: dict = {"bed": bed.as_dict(), "parts": {}}
    source = "prusa-slicer" if use_slicer and slicer() else "estimate"
    out["source"] = source
    out["estimate"] = source == "estimate"
    if source == "prusa-slicer":
        out["profile"] = PROFILE.name
    else:
        out["estimate_rate_mm3_s"] = round(ESTIMATE_RATE_MM3_S, 4)
    totals = {"time_s": 0.0, "filament_mm": 0.0, "mass_g": 0.0, "cost": 0.0}
    for name, mesh in parts.items():
        o = (orientations or {}).get(name) or orient(mesh, split_down.get(name), bed)
        figures = slice_part(mesh, o.rotation, bed, density_g_cm3) if source == "prusa-slicer" \
            else estimate(float(mesh.volume), density_g_cm3)
        cost = figures["mass_g"] / 1000.0 * cost_per_kg
        out["parts"][name] = {"orientation": o.as_dict(), "volume_mm3": round(float(mesh.volume), 2),
                              "time_s": round(figures["time_s"], 1), "time": hms(figures["time_s"]),
                              "filament_mm": round(figures["filament_mm"], 1),
                              "mass_g": round(figures["mass_g"], 2), "cost": round(cost, 2)}
        for k in ("time_s", "filament_mm", "mass_g"):
            totals[k] += figures[k]
        totals["cost"] += cost
    out["total"] = {"time_s": round(totals["time_s"], 1), "time": hms(totals["time_s"]),
                    "filament_mm": round(totals["filament_mm"], 1), "mass_g": round(totals["mass_g"], 2),
                    "cost": round(totals["cost"], 2), "cost_per_kg": cost_per_kg,
                    "all_fit_bed": all(p["orientation"]["fits_bed"] for p in out["parts"].values())}
    return out


def hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}h {s % 3600 // 60:02d}m"
