"""The design parameters: one frozen object for one splint design.

Read from a TOML file (``[design]`` table or top-level keys), overridden by
command-line options, recorded whole in ``report.json``. Lengths in mm.

This module is the one source of defaults: every field of :class:`DesignParams`
carries its default, a help text with its unit, and its allowed values in the
field's ``metadata`` (keys ``help``, ``type``, ``unit``, ``choices``, ``min``,
``max``, ``min_exclusive``, ``optional``), from which the checks in
``__post_init__`` (and the command-line flags) are made. Modules that need a
default outside a ``DesignParams`` import the constants below.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import InputError, ParameterError

UNITS = ("auto", "mm", "cm", "m", "in")
OPTIMIZER_MODES = ("default", "faithful", "off")
KINDS = ("auto", "wrist", "sleeve")
#: Print time and filament: estimated, or from prusa-slicer when on the PATH (splintcad.analysis.printing).
SLICERS = ("none", "auto")
#: Holder template names (``splintcad.templates.TEMPLATES``; a test keeps the two equal).
HOLDERS = ("screw_block", "strap_slot", "clip")
#: Screw sizes the screw block knows (its table: splintcad.templates.sizes).
SCREW_SIZES = ("M2", "M2.5", "M3", "M4", "M5")

BAR_RADIUS_MM = 2.0
#: Node sphere radius over bar radius: 1.25 cuts every bar transversally 0.75 r
#: inside the sphere, so bar and sphere meet at a clear angle.
NODE_RADIUS_FACTOR = 1.25
#: Below this factor sphere and bar are nearly tangent, which OCCT cannot fuse reliably.
MIN_NODE_RADIUS_FACTOR = 1.05
#: Absolute chordal deflection of exported meshes (STL, 3MF), mm.
STL_DEFLECTION_MM = 0.05
#: PLA, g/cm^3.
PLA_DENSITY_G_CM3 = 1.24


def _field(default: Any, help: str, *, type: Any = float, unit: str | None = None, choices: tuple | None = None,
           min: float | None = None, max: float | None = None, min_exclusive: bool = False,
           optional: bool = False) -> Any:
    """A dataclass field whose metadata says how to check it and how to describe it."""
    meta = {"help": help, "type": type, "unit": unit, "choices": choices, "min": min, "max": max,
            "min_exclusive": min_exclusive, "optional": optional}
    return dataclasses.field(default=default, metadata=meta)


def _fmt(value: Any) -> str:
    """A value as a user wrote it: ``2.5``, ``'nope'``, never ``np.float64(2.5)``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None or isinstance(value, str):
        return repr(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return f"{float(value):g}"
    return repr(value)


def _kind(value: Any) -> str:
    return {bool: "a boolean", str: "a string", list: "a list", tuple: "a list", dict: "a table"}.get(
        type(value), f"a {type(value).__name__}")


def _range_text(meta: dict) -> str:
    lo, hi = meta["min"], meta["max"]
    unit = f" {meta['unit']}" if meta["unit"] and meta["unit"] not in ("", "1") else ""
    if lo is not None and hi is not None:
        op = "<" if meta["min_exclusive"] else "<="
        return f"{_fmt(lo)} {op} value <= {_fmt(hi)}{unit}"
    if lo is not None:
        return f"{'>' if meta['min_exclusive'] else '>='} {_fmt(lo)}{unit}"
    return f"<= {_fmt(hi)}{unit}"


def check_value(name: str, value: Any, meta: dict) -> Any:
    """``value`` checked against a field's metadata and normalised (ints to float for
    float fields, numpy scalars to Python ones); raises :class:`ParameterError`."""
    kind = meta["type"]
    if value is None:
        if meta["optional"]:
            return None
        raise ParameterError(name, f"{name} must be given ({_expected(meta)}), got None")
    if kind is str:
        if not isinstance(value, str):
            raise ParameterError(name, f"{name} = {_fmt(value)} is {_kind(value)}; must be one of "
                                       f"{', '.join(map(repr, meta['choices']))}")
        if meta["choices"] and value not in meta["choices"]:
            raise ParameterError(name, f"{name} = {value!r} is not valid; must be one of "
                                       f"{', '.join(map(repr, meta['choices']))}")
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise ParameterError(name, f"{name} = {_fmt(value)} is {_kind(value)}; must be true or false")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ParameterError(name, f"{name} = {_fmt(value)} is {_kind(value)}; must be {_expected(meta)}")
        value = int(value)
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ParameterError(name, f"{name} = {_fmt(value)} is {_kind(value)}; must be {_expected(meta)}")
        value = float(value)
        if not math.isfinite(value):
            raise ParameterError(name, f"{name} = {_fmt(value)} is not finite; must be {_expected(meta)}")
    else:
        return value
    lo, hi = meta["min"], meta["max"]
    if (lo is not None and (value < lo or (meta["min_exclusive"] and value == lo))) or \
            (hi is not None and value > hi):
        raise ParameterError(name, f"{name} = {_fmt(value)} is out of range; must be {_range_text(meta)}")
    return value


def _expected(meta: dict) -> str:
    what = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(meta["type"], "valid")
    if meta["min"] is not None or meta["max"] is not None:
        what += f" {_range_text(meta)}"
    elif meta["unit"]:
        what += f" ({meta['unit']})"
    return what


def _vector(value: Any, what: str) -> tuple[float, float, float]:
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__") or len(value) != 3:
        raise ValueError(f"{what} must be 3 numbers, got {_fmt(value)}")
    out = []
    for x in value:
        if isinstance(x, bool) or not isinstance(x, numbers.Real) or not math.isfinite(float(x)):
            raise ValueError(f"{what} must be 3 finite numbers, got {_fmt(x)} in it")
        out.append(float(x))
    return tuple(out)  # type: ignore[return-value]


@dataclass(frozen=True)
class Plane:
    """A cutting plane: the splint keeps the side the normal points to (mm; the normal need not be unit)."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _vector(self.point, "plane point"))
        object.__setattr__(self, "normal", _vector(self.normal, "plane normal"))
        if not any(self.normal):
            raise ValueError("plane normal must not be zero")

    @classmethod
    def parse(cls, value: Any) -> "Plane":
        """From ``{"point": [..], "normal": [..]}``, ``[[p], [n]]`` or ``"px,py,pz,nx,ny,nz"``."""
        if isinstance(value, Plane):
            return value
        if isinstance(value, str):
            try:
                nums = [float(x) for x in value.replace(";", ",").split(",") if x.strip()]
            except ValueError:
                nums = []
            if len(nums) != 6:
                raise ValueError(f"plane {value!r}: expected 6 numbers px,py,pz,nx,ny,nz")
            return cls(tuple(nums[:3]), tuple(nums[3:]))  # type: ignore[arg-type]
        if isinstance(value, dict):
            missing = [k for k in ("point", "normal") if k not in value]
            extra = sorted(set(value) - {"point", "normal"})
            if missing or extra:
                raise ValueError(f"plane {_fmt(value)}: needs exactly the keys 'point' and 'normal' "
                                 f"(missing {missing}, unknown {extra})")
            return cls(value["point"], value["normal"])
        if isinstance(value, (list, tuple)) and len(value) == 2:
            return cls(value[0], value[1])
        raise ValueError(f"plane {_fmt(value)}: give {{point = [x, y, z], normal = [x, y, z]}} "
                         f"or 'px,py,pz,nx,ny,nz'")


@dataclass(frozen=True)
class DesignParams:
    """Everything that defines one splint design. Lengths in mm.

    Every field is checked when the object is made (type, finite, range,
    allowed names); a bad value raises :class:`splintcad.errors.ParameterError`
    (a ``ValueError``) naming the field and what it may be. Each field's help
    text and limits are in its ``metadata`` (see :func:`fields`).

    Trim: ``trim_distal_mm`` / ``trim_proximal_mm`` are positions along the
    limb axis measured from the distal end of the scan (the hand); ``None``
    uses the fractions of the axial length (0 = distal end, 1 = proximal end).
    ``planes`` are extra user planes; the splint keeps the side each normal
    points to. ``node_radius_mm`` ``None`` means ``node_radius_factor *
    bar_radius_mm``.

    Kind: ``kind`` chooses the region (:mod:`splintcad.mesh.trim`); a ``wrist``
    splint's rims are placed relative to landmarks (wrist, knuckles, distal
    palmar crease, thumb), ``sleeve`` uses the trim positions above.
    """

    units: str = _field("auto", "unit of the scan file; auto infers mm/cm/m/in from the limb's size "
                                "(metric when inches fit too) and refuses a size that fits none or two metric units", type=str, choices=UNITS)
    scale_mm_per_unit: float | None = _field(None, "mm per unit of a unitless scan file (overrides units)",
                                             unit="mm", min=0.0, max=1e6, min_exclusive=True, optional=True)
    bar_radius_mm: float = _field(BAR_RADIUS_MM, "radius of every bar; bar centrelines sit this far off the skin (mm)",
                                  unit="mm", min=0.25, max=10.0)
    clearance_mm: float = _field(0.0, "extra gap between skin and bars, room for padding (mm)", unit="mm",
                                 min=0.0, max=20.0)
    trim_distal_mm: float | None = _field(None, "distal cut, mm from the distal end of the scan "
                                                "(default: trim_distal_fraction)", unit="mm", min=0.0,
                                          max=5000.0, optional=True)
    trim_proximal_mm: float | None = _field(None, "proximal cut, mm from the distal end of the scan "
                                                  "(default: trim_proximal_fraction)", unit="mm", min=0.0,
                                            max=5000.0, optional=True)
    trim_distal_fraction: float = _field(0.06, "distal cut as a fraction of the axial length (0 = distal end)",
                                         unit="1", min=0.0, max=1.0)
    trim_proximal_fraction: float = _field(0.85, "proximal cut as a fraction of the axial length "
                                                 "(1 = proximal end)", unit="1", min=0.0, max=1.0)
    planes: tuple[Plane, ...] = _field((), "extra cutting planes px,py,pz,nx,ny,nz (mm); the splint keeps the "
                                           "side each normal points to", type=Plane)
    kind: str = _field("auto", "splint kind: wrist (crosses the wrist onto the palm, thumb left free), sleeve "
                               "(a band between the trim positions) or auto (wrist when the scan shows a hand "
                               "with a thumb, else sleeve)", type=str, choices=KINDS)
    wrist_proximal_fraction: float = _field(2.0 / 3.0, "wrist splint: proximal rim this fraction of the "
                                                       "forearm's length proximal of the wrist", unit="1",
                                            min=0.0, max=1.5, min_exclusive=True)
    proximal_margin_mm: float = _field(30.0, "wrist splint: proximal rim at least this far short of the scan's "
                                             "proximal end (mm)", unit="mm", min=0.0, max=1000.0)
    distal_offset_mm: float = _field(5.0, "wrist splint: distal rim this far proximal of the distal palmar "
                                          "crease and the knuckles, so the fingers flex (mm)", unit="mm",
                                     min=0.0, max=1000.0)
    thumb_clearance_mm: float = _field(4.0, "wrist splint: the thumb opening's rim bars stay at least this far "
                                            "from the thumb's skin (mm)", unit="mm", min=0.0, max=50.0)
    rim_bar_radius_mm: float | None = _field(None, "radius of the rim bars, the lattice's boundary edges (mm; "
                                                   "default rim_bar_factor x bar_radius_mm)", unit="mm",
                                             min=0.0, max=10.0, min_exclusive=True, optional=True)
    rim_bar_factor: float = _field(1.25, "rim bar radius over bar radius (when rim_bar_radius_mm is not given)",
                                   unit="1", min=1.0, max=3.0)
    spacing_mm: float = _field(13.0, "wanted strut length of the lattice (mm)", unit="mm", min=2.0, max=60.0)
    optimizer: str = _field("default", "lattice optimiser: default (best measures), faithful (the paper's "
                                       "scheme) or off", type=str, choices=OPTIMIZER_MODES)
    node_radius_mm: float | None = _field(None, "node sphere radius (mm; default node_radius_factor x "
                                                "bar_radius_mm)", unit="mm", min=0.0, max=30.0,
                                          min_exclusive=True, optional=True)
    node_radius_factor: float = _field(NODE_RADIUS_FACTOR, "node sphere radius over bar radius", unit="1",
                                       min=MIN_NODE_RADIUS_FACTOR, max=3.0)
    stl_deflection_mm: float = _field(STL_DEFLECTION_MM, "absolute chordal deflection of exported STL/3MF (mm)",
                                      unit="mm", min=0.005, max=1.0)
    density_g_cm3: float = _field(PLA_DENSITY_G_CM3, "material density for the weights (g/cm3; PLA 1.24)",
                                  unit="g/cm3", min=0.05, max=25.0)
    cost_per_kg: float = _field(20.0, "material price for the cost in the report (currency per kg)",
                                unit="1/kg", min=0.0, max=1e5)
    design_load_n: float = _field(100.0, "load the strength safety factors refer to (N; docs/analysis.md)", unit="N",
                                  min=0.0, max=1e5, min_exclusive=True)
    bed_x_mm: float = _field(250.0, "printer bed width (mm)", unit="mm", min=10.0, max=5000.0)
    bed_y_mm: float = _field(210.0, "printer bed depth (mm)", unit="mm", min=10.0, max=5000.0)
    bed_z_mm: float = _field(210.0, "printer build height (mm)", unit="mm", min=10.0, max=5000.0)
    slicer: str = _field("none", "print time and filament: none (estimated from the volume) or auto "
                                 "(prusa-slicer when on the PATH; minutes per part)", type=str, choices=SLICERS)
    target_open_area_pct: float | None = _field(None, "design by target: choose spacing and bar radius for at "
                                                      "least this open area (percent)", unit="percent", min=0.0,
                                                max=100.0, optional=True)
    min_stiffness_n_per_mm: float | None = _field(None, "design by target: at least this bending stiffness "
                                                        "(N/mm)", unit="N/mm", min=0.0, max=1e6, optional=True)
    max_weight_g: float | None = _field(None, "design by target: at most this estimated weight (grams)", unit="g",
                                        min=0.0, max=1e5, min_exclusive=True, optional=True)
    spacing_min_mm: float = _field(9.0, "smallest spacing the design-by-target search tries (mm)", unit="mm",
                                   min=2.0, max=60.0)
    spacing_max_mm: float = _field(17.0, "largest spacing the search tries (mm)", unit="mm", min=2.0, max=60.0)
    bar_radius_min_mm: float = _field(1.5, "smallest bar radius the search tries (mm)", unit="mm", min=0.25,
                                      max=10.0)
    bar_radius_max_mm: float = _field(2.5, "largest bar radius the search tries (mm)", unit="mm", min=0.25,
                                      max=10.0)
    split_angle_deg: float = _field(0.0, "rotation of the split plane about the limb axis (deg)", unit="deg",
                                    min=-360.0, max=360.0)
    split_gap_mm: float = _field(0.3, "gap between the two parts, print tolerance (mm)", unit="mm",
                                 min=0.0, max=5.0)
    holders_per_side: int = _field(3, "holder pairs along each split line", type=int, min=1, max=12)
    holder: str = _field("screw_block", "holder template", type=str, choices=HOLDERS)
    holder_clearance_mm: float = _field(0.5, "gap between the skin and a holder's skin-facing side, which "
                                             "follows the skin at this distance (mm)", unit="mm", min=0.0, max=10.0)
    screw_size: str = _field("M3", "metric size of the screw blocks' screws and nuts; the report's hardware "
                                   "list follows it", type=str, choices=SCREW_SIZES)
    seed: int = _field(0, "random seed (the built-in example's noise)", type=int, min=0, max=2**32 - 1)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.metadata.get("type") is Plane:
                object.__setattr__(self, f.name, _planes(f.name, getattr(self, f.name)))
            elif f.metadata:
                object.__setattr__(self, f.name, check_value(f.name, getattr(self, f.name), f.metadata))
        if self.spacing_mm <= 2 * self.bar_radius_mm:
            raise ParameterError("spacing_mm", f"spacing_mm = {_fmt(self.spacing_mm)} must exceed the bar diameter "
                                               f"2 x bar_radius_mm = {_fmt(2 * self.bar_radius_mm)} mm, or every hole "
                                               f"is closed")
        if not self.trim_distal_fraction < self.trim_proximal_fraction:
            raise ParameterError("trim_distal_fraction",
                                 f"trim_distal_fraction = {_fmt(self.trim_distal_fraction)} must be smaller than "
                                 f"trim_proximal_fraction = {_fmt(self.trim_proximal_fraction)}")
        if (self.trim_distal_mm is not None and self.trim_proximal_mm is not None
                and self.trim_distal_mm >= self.trim_proximal_mm):
            raise ParameterError("trim_distal_mm", f"trim_distal_mm = {_fmt(self.trim_distal_mm)} must be smaller "
                                                   f"than trim_proximal_mm = {_fmt(self.trim_proximal_mm)}")
        for low, high in (("spacing_min_mm", "spacing_max_mm"), ("bar_radius_min_mm", "bar_radius_max_mm")):
            if getattr(self, low) > getattr(self, high):
                raise ParameterError(low, f"{low} = {_fmt(getattr(self, low))} must not exceed "
                                          f"{high} = {_fmt(getattr(self, high))}")
        if self.node_radius < MIN_NODE_RADIUS_FACTOR * self.bar_radius_mm:
            raise ParameterError("node_radius_mm", f"node_radius_mm = {_fmt(self.node_radius)} must be at least "
                                                   f"{MIN_NODE_RADIUS_FACTOR} x bar_radius_mm = "
                                                   f"{_fmt(MIN_NODE_RADIUS_FACTOR * self.bar_radius_mm)} mm")

    @property
    def offset_mm(self) -> float:
        """Distance from skin to bar centreline."""
        return self.bar_radius_mm + self.clearance_mm

    @property
    def rim_bar_radius(self) -> float:
        """Radius of the rim bars in mm."""
        return self.rim_bar_radius_mm if self.rim_bar_radius_mm is not None else self.rim_bar_factor * self.bar_radius_mm

    @property
    def node_radius(self) -> float:
        """Node sphere radius in mm."""
        return self.node_radius_mm if self.node_radius_mm is not None else self.node_radius_factor * self.bar_radius_mm

    @property
    def has_targets(self) -> bool:
        """True when a design-by-target search should choose spacing and bar radius."""
        return any(v is not None for v in (self.target_open_area_pct, self.min_stiffness_n_per_mm,
                                           self.max_weight_g))

    def replace(self, **changes: Any) -> "DesignParams":
        """A copy with some fields changed (``None`` values are ignored)."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ParameterError(unknown[0], f"unknown design parameters {unknown}; known: {field_names()}")
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_toml(cls, path: str | os.PathLike, **overrides: Any) -> "DesignParams":
        """Read a design file; any problem is an :class:`InputError` naming the file and the key.

        ``overrides`` (``None`` values ignored) win over the file; a bad
        override raises :class:`ParameterError` (it is not the file's fault).
        """
        path = Path(path)
        data = read_toml(path)
        if "design" in data:
            design = data["design"]
            if not isinstance(design, dict):
                raise InputError(path, f"design = {_fmt(design)}: 'design' must be a table ([design]) of "
                                       f"design parameters")
            outside = sorted(set(data) - {"design"})
            if outside:
                raise InputError(path, f"keys {outside} are outside the [design] table; put every design "
                                       f"parameter under [design]")
            data = design
        known = field_names()
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise InputError(path, f"unknown design parameters {unknown}; known: {known}")
        overrides = {k: v for k, v in overrides.items() if v is not None}
        try:
            return cls(**{**data, **overrides})
        except ParameterError as exc:
            if exc.field in overrides:
                raise
            raise InputError(path, str(exc)) from None
        except ValueError as exc:  # a plane's own check
            raise InputError(path, str(exc)) from None


def _planes(name: str, value: Any) -> tuple[Plane, ...]:
    if isinstance(value, (Plane, str, dict)) or not isinstance(value, (list, tuple)):
        raise ParameterError(name, f"{name} must be a list of planes, got {_kind(value)}")
    out = []
    for i, p in enumerate(value):
        try:
            out.append(Plane.parse(p))
        except ValueError as exc:
            raise ParameterError(name, f"{name}[{i}]: {exc}") from None
    return tuple(out)


def fields() -> tuple[dataclasses.Field, ...]:
    """The :class:`DesignParams` fields, each with ``metadata`` (help, type, unit, choices, min, max)."""
    return dataclasses.fields(DesignParams)


def field_names() -> list[str]:
    return [f.name for f in fields()]


def read_toml(path: str | os.PathLike) -> dict:
    """A TOML file's table; a missing, unreadable or invalid file is an :class:`InputError`."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
        return tomllib.loads(text)
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except IsADirectoryError:
        raise InputError(path, "is a folder; give a TOML file") from None
    except PermissionError:
        raise InputError(path, "cannot be read (permission denied)") from None
    except UnicodeDecodeError:
        raise InputError(path, "is not a text (UTF-8) file; give a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(path, f"not valid TOML ({exc})") from None
    except OSError as exc:
        raise InputError(path, f"cannot be read ({exc.strerror or exc})") from None
