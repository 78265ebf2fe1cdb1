"""Scenes: a TOML description of one impact simulation, validated field by field.

A scene names the material, the lattice and target region, clamped regions, the indenter, the time
stepping, the output and which force terms are on.  `load_scene` reads a built-in scene by name or a
TOML file; `--set key=value` overrides any field (``apply_overrides``).  Every error names the field,
the value and what is allowed.  docs/scenes.md, generated from the schema, documents every field.

A validated `Scene` holds each table as a frozen dataclass made from the schema itself (`RunSection`,
`MaterialSection`, ...; one attribute per field: ``scene.run.dt``); ``Scene.raw`` keeps the table as read.
"""

from __future__ import annotations

import copy
import json
import math
import tomllib
import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from pdjax.errors import SceneError
from pdjax.lattice import AXES, Region


# Node types index tables of every pair of types ((T+1)^2 entries each), so a type of 1e12 would ask for
# more memory than exists; LAMMPS scripts use a handful.
MAX_NODE_TYPE = 1000
# No impact pdjax models is faster (hypervelocity impacts reach about 10 km/s); 1e300 m/s would move the
# indenter past every float at its first step.
MAX_SPEED = 1e5  # m/s
# The node volume is the lattice cell a^3 it stands for, give or take a correction; LAMMPS's default,
# 1 m^3 whatever the spacing (a script without `set volume`), is 1e10 cells at a = 0.5 mm and runs.  Beyond
# these factors a volume is at the edge of floating point (1e300: the stability limits come out NaN).
VOLUME_FACTORS = (1e-30, 1e30)


# --- the schema: section -> field -> (kind, default, help) -------------------------------------------
REQUIRED = object()
_REGION = {
    "shape": ("choice:block,sphere,cylinder", REQUIRED, "region shape"),
    "side": ("choice:in,out", "in", "select the inside or the outside"),
    "bounds": ("floats:6", None, "block: xlo xhi ylo yhi zlo zhi (m)"),
    "center": ("floats", None, "sphere: [x, y, z]; cylinder: the two coordinates across its axis (m)"),
    "radius": ("positive", None, "sphere or cylinder radius (m)"),
    "axis": ("choice:x,y,z", "z", "cylinder axis"),
    "lo": ("float", None, "cylinder: lower end along the axis (m)"),
    "hi": ("float", None, "cylinder: upper end along the axis (m)"),
}
SCHEMA: dict[str, dict[str, tuple]] = {
    "material": {
        "density": ("positive", REQUIRED, "mass density rho (kg/m^3)"),
        "micromodulus": ("positive", None, "PMB micromodulus c (N/m^6); or give bulk_modulus"),
        "bulk_modulus": ("positive", None, "bulk modulus K (Pa): c = 18 K / (pi horizon^4)"),
        "horizon": ("positive", REQUIRED, "horizon delta (m); bonds join pairs with r0 <= delta"),
        "s00": ("positive", REQUIRED, "critical stretch parameter s00"),
        "alpha": ("fraction", 0.0, "critical stretch parameter alpha, 0 <= alpha < 1 (Eq. 8)"),
    },
    "lattice": {
        "spacing": ("positive", REQUIRED, "simple-cubic lattice spacing a (m)"),
        "volume": ("positive", None, "node volume (m^3); default a^3"),
    },
    "target": _REGION,
    "clamp": _REGION,  # a list of regions ([[clamp]] tables); their nodes are held fixed
    "indenter": {
        "shape": ("choice:sphere,plane", "sphere", "indenter shape: a sphere, or an axis-aligned plane (wall)"),
        "stiffness": ("positive", REQUIRED, "LAMMPS fix indent K: force density K (R - r)^2 (N/m^5)"),
        "radius": ("positive", None, "sphere: radius R (m)"),
        "center": ("floats:3", None, "sphere: centre at t = 0 (m)"),
        "axis": ("choice:x,y,z", None, "plane: the axis it is perpendicular to"),
        "position": ("float", None, "plane: its position along the axis at t = 0 (m)"),
        "side": ("choice:lo,hi", None, "plane: lo pushes nodes below it up the axis, hi pushes nodes above it down"),
        "velocity": ("floats:3", REQUIRED, "constant velocity of the centre or plane (m/s)"),
    },
    "velocity": {  # a list of [[velocity]] tables, applied in order to every node (LAMMPS velocity all ...)
        "kind": ("choice:set,ramp", REQUIRED, "set: every node gets `value`; ramp: one component varies linearly"),
        "value": ("floats:3", None, "set: [vx, vy, vz] (m/s)"),
        "component": ("choice:x,y,z", None, "ramp: the velocity component it sets"),
        "vlo": ("float", None, "ramp: velocity at coordinate lo (m/s)"),
        "vhi": ("float", None, "ramp: velocity at coordinate hi (m/s)"),
        "axis": ("choice:x,y,z", None, "ramp: the coordinate it varies along"),
        "lo": ("float", None, "ramp: coordinate where the velocity is vlo (m); nodes below get vlo"),
        "hi": ("float", None, "ramp: coordinate where the velocity is vhi (m); nodes above get vhi"),
        "sum": ("bool", False, "add to the velocity instead of replacing it"),
    },
    "types": {**_REGION, "type": ("count", REQUIRED, "node type given to the region's nodes (1 = the default)")},
    "pair": {  # a list of [[pair]] tables: the coefficients of one pair of node types
        "types": ("types", REQUIRED, "the two node types [I, J] (order does not matter)"),
        "micromodulus": ("positive", REQUIRED, "c of this pair (N/m^6)"),
        "horizon": ("nonnegative", REQUIRED, "horizon of this pair (m); 0: no bonds between them"),
        "s00": ("positive", REQUIRED, "s00 of this pair"),
        "alpha": ("fraction", 0.0, "alpha of this pair"),
    },
    "run": {
        "dt": ("positive", REQUIRED, "time step (s)"),
        "steps": ("count", REQUIRED, "number of steps"),
        "max_steps": ("count", 10_000_000, "refuse a run of more steps than this (a typo like 1e12 would run for "
                      "years); raise it to run longer"),
        "output_every": ("count", 100, "steps between output frames"),
        "setup_at": ("steps", (), "steps at which LAMMPS's set-up runs again (a script's later run commands): the "
                     "forces recomputed and the bonds tested again at the same positions; the LAMMPS reader fills it in; steps from run.steps on apply when a resumed run goes on)"),
        "dtype": ("choice:float64,float32", "float64", "floating-point precision"),
        "arithmetic": ("choice:lammps,displacement", None, "bond geometry: lammps (from absolute positions, rounded "
                       "as LAMMPS rounds them; float64 only) or displacement (from reference bond + displacements); "
                       "default lammps in float64, displacement in float32"),
        "gather": ("choice:coordinates,rows", "coordinates", "how bond partners are read: one gather per "
                   "coordinate or one per partner of its three values; the same numbers, only the speed differs"),
        "bond_kernel": ("choice:auto,compiled,jax", "auto", "how the bond family's forces and breaking are computed: "
                        "compiled (one C++ pass over each bond, built on first use; CPU, one material, one device), "
                        "jax (the JAX kernel, everywhere), or auto (compiled where it applies and builds, else jax); "
                        "the two agree to round-off"),
        "contact_kernel": ("choice:auto,compiled,jax", "auto", "how the contact pairs outside the bond family are "
                           "found: compiled (a C++ search at every force call, no list; CPU, one material, one device), "
                           "jax (a Verlet list, everywhere), or auto (compiled where it applies and builds, else jax); "
                           "the two agree to round-off"),
    },
    "terms": {
        "bonds": ("bool", True, "PMB bond forces"),
        "breakage": ("bool", True, "bond breaking with s00 and alpha"),
        "contact": ("bool", True, "short-range contact between all nodes"),
        "indenter": ("bool", True, "the rigid indenter (needs an [indenter] table)"),
    },
    "damage": {
        "model": ("choice:sharp,smooth", "sharp", "bond breaking: sharp (LAMMPS peri/pmb) or smooth (differentiable)"),
        "width": ("width", 0.1, "smooth model: width w of the breaking band, in units of s00, 0 < w < 1"),
    },
    "contact": {
        "skin": ("positive", 0.5, "Verlet-list skin in lattice spacings"),
        "capacity": ("count", 16, "initial partners per node in the contact list (grows on overflow)"),
        "cell_capacity": ("count", 32, "initial nodes per row of three cells (grows on overflow)"),
        "fast": ("count0|auto", "auto", "fastest nodes whose contacts are searched at every step, so that fast "
                                    "debris does not rebuild the whole list (0: plain Verlet list; auto: 256, at "
                                    "most 1/16 of the nodes, once rebuilds of a large list come at most steps)"),
    },
    "metrics": {
        "axis": ("choice:x,y,z", "y", "impact axis, along which the plate thickness runs"),
        "thickness": ("positive", None, "plate thickness (m); default the target's extent along the axis"),
        "damage_temperature": ("nonnegative", 0.05, "smooth metrics: temperature of the test damage < 0.5 (0: sharp)"),
        "length_temperature": ("nonnegative", None, "smooth metrics: temperature (m) of the test |dy| < thickness; "
                                                   "default 0.1 lattice spacing (0: sharp)"),
        "deflection_temperature": ("nonnegative", None, "smooth metrics: temperature (m) of the soft maximum of the "
                                                       "deflection; default 0.05 lattice spacing (0: sharp)"),
        "track_deflection": ("bool", True, "follow each node's deflection along the axis at every step, for the peak "
                             "and permanent back-face deflections (two values per node in the state and the frames)"),
    },
    "output": {
        "path": ("str", None, "HDF5 file; default <scene name>.h5"),
        "dump": ("str", None, "also write a LAMMPS text dump (id type x y z c_damage) to this file"),
        "dump_columns": ("str", "id type x y z c_damage", "the dump's columns, LAMMPS names in any order: id, type, "
                         "mass (the density), x, y, z, xu, yu, zu (= x, y, z), vx, vy, vz, fx, fy, fz (force "
                         "density, N/m^3) and c_NAME (the damage, written under that name)"),
        "dump_format": ("str", None, "one C format per dump column (LAMMPS dump_modify format line), e.g. "
                        "'%d %d %.15g %.15g %.15g %g'; default %d for id and type, %.8g for c_NAME, %.10g else"),
        "dump_every": ("count", None, "steps between dump frames (LAMMPS dump N: step 0 and every N steps), a "
                       "multiple of run.output_every; default every output frame"),
        "stability_check": ("bool", True, "stop a run whose energy or positions blow up"),
        "warnings": ("bool", True, "print the warnings of pdjax.sanity (an indenter that starts inside the target, "
                     "one faster than half a lattice spacing per step, unused [[pair]] types)"),
    },
}
TOP = {"name": ("name", "scene", "scene name (outputs default to <name>.h5)"), "description": ("str", "", "what the scene models")}
SECTIONS_LIST = {"clamp", "velocity", "types", "pair"}


# --- the validated tables as frozen dataclasses, their fields made from the schema ---------------------
def _annotation(kind: str, default: Any) -> Any:
    """The Python type of a validated value of ``kind`` (what `_check` returns); ``| None`` when the
    field defaults to None."""
    if kind in ("str", "name") or kind.startswith("choice:"):
        t: Any = str
    elif kind == "bool":
        t = bool
    elif kind in ("count", "count0"):
        t = int
    elif kind == "count0|auto":
        t = int | str
    elif kind == "types":
        t = tuple[int, int]
    elif kind == "steps":
        t = tuple[int, ...]
    elif kind.startswith("floats"):
        t = tuple[float, ...]
    else:
        t = float
    return t | None if default is None else t


def _section_class(section: str) -> type:
    """A frozen dataclass with one field per field of ``SCHEMA[section]``, in the schema's order, typed
    from its kind and defaulting to its default (none for a required field; keyword-only)."""
    fields = []
    for key, (kind, default, _) in SCHEMA[section].items():
        spec = field() if default is REQUIRED else field(default=default)
        fields.append((key, _annotation(kind, default), spec))
    name = "".join(part.capitalize() for part in section.split("_")) + "Section"
    cls = dataclasses.make_dataclass(name, fields, frozen=True, eq=True, kw_only=True,
                                     namespace={"__module__": __name__})
    cls.__doc__ = (f"The validated [{'[' + section + ']' if section in SECTIONS_LIST else section}] table of a scene: "
                   f"one attribute per field of ``SCHEMA[{section!r}]`` (see docs/scenes.md).")
    return cls


MaterialSection = _section_class("material")
LatticeSection = _section_class("lattice")
IndenterSection = _section_class("indenter")
VelocitySection = _section_class("velocity")  # one [[velocity]] table
PairSection = _section_class("pair")  # one [[pair]] table
RunSection = _section_class("run")
TermsSection = _section_class("terms")
DamageSection = _section_class("damage")
ContactSection = _section_class("contact")
MetricsSection = _section_class("metrics")
OutputSection = _section_class("output")
SECTION_CLASSES: dict[str, type] = {
    "material": MaterialSection, "lattice": LatticeSection, "indenter": IndenterSection,
    "velocity": VelocitySection, "pair": PairSection, "run": RunSection, "terms": TermsSection,
    "damage": DamageSection, "contact": ContactSection, "metrics": MetricsSection, "output": OutputSection}


def _check(path: str, kind: str, value: Any):
    """Validate one value; return it normalised, or raise SceneError naming ``path``."""

    def bad(allowed: str):
        return SceneError(f"scene field '{path}' = {value!r}: {allowed}")

    if kind == "str":
        if not isinstance(value, str):
            raise bad("must be a string")
        return value
    if kind == "name":  # outputs are named after it, so it must stay in the folder they are written to
        if not isinstance(value, str):
            raise bad("must be a string")
        sep = next((c for c in ("/", "\\", "\0") if c in value), None)
        if not value.strip() or value in (".", "..") or sep:
            raise bad("must be a plain name without folders, since outputs default to <name>.h5"
                      + (f" (it contains {sep!r})" if sep else ""))
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad("must be true or false")
        return value
    if kind.startswith("choice:"):
        options = kind.split(":", 1)[1].split(",")
        if value not in options:
            raise bad(f"must be one of {', '.join(options)}")
        return value
    if kind == "types":
        if (not isinstance(value, list) or len(value) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_NODE_TYPE for v in value)):
            raise bad(f"must be two node types, integers from 1 to {MAX_NODE_TYPE}, e.g. [2, 3]")
        return tuple(value)
    if kind == "steps":
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0
                                                           for v in value):
            raise bad("must be a list of step numbers, integers >= 0, e.g. [25, 50]")
        return tuple(sorted(set(value)))
    if kind == "count":
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise bad("must be a positive integer")
        return value
    if kind.startswith("count0"):
        if kind.endswith("|auto") and value == "auto":
            return value
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise bad("must be an integer >= 0" + (" or \"auto\"" if kind.endswith("|auto") else ""))
        return value
    if kind.startswith("floats"):
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise bad("must be a list of numbers")
        if ":" in kind and len(value) != int(kind.split(":")[1]):
            raise bad(f"must have {kind.split(':')[1]} numbers")
        if not all(math.isfinite(v) for v in value):
            raise bad("must be finite")
        return tuple(float(v) for v in value)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise bad("must be a finite number")
    value = float(value)
    if kind == "positive" and value <= 0:
        raise bad("must be > 0")
    if kind == "nonnegative" and value < 0:
        raise bad("must be >= 0")
    if kind == "width" and not 0.0 < value < 1.0:
        raise bad("must satisfy 0 < width < 1 (the band of overstretch, in units of s00, over which a bond breaks)")
    if kind == "fraction" and not 0.0 <= value < 1.0:
        raise bad("must satisfy 0 <= alpha < 1")
    return value


def _section(name: str, raw: Any, schema: dict) -> dict:
    if not isinstance(raw, dict):
        raise SceneError(f"scene field '{name}' must be a table, got {raw!r}")
    unknown = sorted(set(raw) - set(schema))
    if unknown:
        raise SceneError(f"unknown scene field '{name}.{unknown[0]}'; allowed in [{name}]: {', '.join(schema)}")
    out = {}
    for key, (kind, default, _) in schema.items():
        if key in raw:
            out[key] = _check(f"{name}.{key}", kind, raw[key])
        elif default is REQUIRED:
            raise SceneError(f"scene field '{name}.{key}' is missing ({schema[key][2]})")
        else:
            out[key] = default
    return out


def region_from_table(name: str, raw: dict) -> Region:
    r = _section(name, raw, _REGION)
    need = {"block": ["bounds"], "sphere": ["center", "radius"], "cylinder": ["center", "radius", "lo", "hi"]}[r["shape"]]
    for key in need:
        if r[key] is None:
            raise SceneError(f"scene field '{name}.{key}' is missing: a {r['shape']} region needs {', '.join(need)}")
    if r["shape"] == "block":
        b = r["bounds"]
        for d, ax in enumerate("xyz"):
            if b[2 * d + 1] < b[2 * d]:
                raise SceneError(f"scene field '{name}.bounds' = {list(b)}: {ax}hi must be >= {ax}lo")
    if r["shape"] == "sphere" and len(r["center"]) != 3:
        raise SceneError(f"scene field '{name}.center' = {list(r['center'])}: a sphere needs [x, y, z]")
    if r["shape"] == "cylinder":
        if len(r["center"]) != 2:
            raise SceneError(f"scene field '{name}.center' = {list(r['center'])}: a cylinder needs the two coordinates across its axis")
        if r["hi"] < r["lo"]:
            raise SceneError(f"scene field '{name}.hi' = {r['hi']}: must be >= lo = {r['lo']}")
    return Region(shape=r["shape"], side=r["side"], bounds=r["bounds"] or (), center=r["center"] or (),
                  radius=r["radius"] or 0.0, axis=r["axis"], lo=r["lo"] or 0.0, hi=r["hi"] or 0.0)


def micromodulus(bulk_modulus: float, horizon: float) -> float:
    """PMB's micromodulus c = 18 K / (pi horizon^4) (N/m^6) of the bulk modulus K (Pa) and the
    horizon (m), LAMMPS's peri/pmb with the bond force's partial volumes (what a scene without
    material.micromodulus uses)."""
    return 18.0 * bulk_modulus / (math.pi * horizon ** 4)


@dataclass(frozen=True)
class Scene:
    """A validated scene.  ``raw`` keeps the table it was made from (stored with every output file)."""

    name: str
    description: str
    material: MaterialSection
    lattice: LatticeSection
    target: Region
    clamps: tuple[Region, ...]
    indenter: IndenterSection | None
    velocities: tuple[VelocitySection, ...]
    types: tuple[tuple[int, Region], ...]
    pairs: tuple[PairSection, ...]
    run: RunSection
    terms: TermsSection
    contact: ContactSection
    metrics: MetricsSection
    output: OutputSection
    damage: DamageSection = field(default_factory=DamageSection)
    raw: dict = field(repr=False, compare=False, default_factory=dict)

    @property
    def micromodulus(self) -> float:
        m = self.material
        if m.micromodulus is not None:
            return m.micromodulus
        return micromodulus(m.bulk_modulus, m.horizon)

    @property
    def node_volume(self) -> float:
        return self.lattice.volume or self.lattice.spacing ** 3

    @property
    def impact_axis(self) -> int:
        return AXES[self.metrics.axis]

    @property
    def thickness(self) -> float:
        """Plate thickness used by the metrics: the target's extent along the impact axis."""
        return self.metrics.thickness or self.target.extent(self.impact_axis)

    def to_toml(self) -> str:
        return dumps_toml(self.raw)

    def with_overrides(self, overrides: list[str] | dict) -> "Scene":
        """This scene with ``overrides`` (``--set`` strings or a dict) applied, validated again."""
        return scene_from_dict(apply_overrides(self.raw, overrides))


def scene_from_dict(raw: dict) -> Scene:
    """Validate a scene table (as read from TOML)."""
    raw = copy.deepcopy(raw)
    allowed = set(TOP) | set(SCHEMA)
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise SceneError(f"unknown scene field '{unknown[0]}'; allowed top-level fields: {', '.join(sorted(allowed))}")
    top = {k: _check(k, kind, raw.get(k, d)) for k, (kind, d, _) in TOP.items()}
    for sec in ("material", "lattice", "target", "run"):
        if sec not in raw:
            raise SceneError(f"scene has no [{sec}] table (required)")
    material, lattice = _material_lattice(raw)
    target = region_from_table("target", raw["target"])
    if target.side == "out":
        raise SceneError("scene field 'target.side' = 'out': a target must be the inside of a region")
    clamps = _clamps(raw)
    terms = _section("terms", raw.get("terms", {}), SCHEMA["terms"])
    indenter = _indenter(raw, terms)
    velocities = _velocities(raw)
    types, pairs = _types_and_pairs(raw)
    run = _run(raw)
    contact = _section("contact", raw.get("contact", {}), SCHEMA["contact"])
    if terms["contact"] and material["horizon"] < 1.5 * lattice["spacing"]:
        raise SceneError(f"scene field 'material.horizon' = {material['horizon']!r}: the contact term needs a horizon of "
                         f"at least 1.5 lattice spacings ({1.5 * lattice['spacing']!r}); raise it or set terms.contact = false")
    metrics = _section("metrics", raw.get("metrics", {}), SCHEMA["metrics"])
    _check_thickness(target, metrics)
    damage = _section("damage", raw.get("damage", {}), SCHEMA["damage"])
    output = _output(raw, run)
    return Scene(name=top["name"], description=top["description"], material=MaterialSection(**material),
                 lattice=LatticeSection(**lattice), target=target, clamps=clamps,
                 indenter=None if indenter is None else IndenterSection(**indenter),
                 velocities=tuple(VelocitySection(**v) for v in velocities), types=tuple(types),
                 pairs=tuple(PairSection(**p) for p in pairs), run=RunSection(**run), terms=TermsSection(**terms),
                 contact=ContactSection(**contact), metrics=MetricsSection(**metrics), output=OutputSection(**output),
                 damage=DamageSection(**damage), raw=raw)


def _material_lattice(raw: dict) -> tuple[dict, dict]:
    material = _section("material", raw["material"], SCHEMA["material"])
    if (material["micromodulus"] is None) == (material["bulk_modulus"] is None):
        raise SceneError("scene fields 'material.micromodulus' and 'material.bulk_modulus': give exactly one of them")
    lattice = _section("lattice", raw["lattice"], SCHEMA["lattice"])
    _check_volume(lattice)
    if material["horizon"] < lattice["spacing"]:
        raise SceneError(f"scene field 'material.horizon' = {material['horizon']!r}: must be >= lattice.spacing = "
                         f"{lattice['spacing']!r} (a horizon below the spacing has no bonds); 3 spacings is usual")
    return material, lattice


def _check_thickness(target: Region, metrics: dict) -> None:
    """A target of zero extent along the impact axis is one layer of nodes, and the metrics' plate
    thickness (its extent, unless metrics.thickness gives one) would be 0."""
    ax = metrics["axis"]
    if metrics["thickness"] is not None or target.extent(AXES[ax]) > 0:
        return
    if target.shape == "cylinder":
        raise SceneError(f"scene fields 'target.lo' = {target.lo!r} and 'target.hi' = {target.hi!r}: the target has "
                         f"zero thickness along the impact axis {ax} (metrics.axis), one layer of nodes with no plate "
                         "thickness for the metrics; give hi > lo (plate-impact: lo = -0.002, hi = 0.0)")
    raise SceneError(f"scene field 'target.bounds' = {list(target.bounds)}: the target has zero thickness along the "
                     f"impact axis {ax} (metrics.axis: {ax}lo = {ax}hi), one layer of nodes with no plate thickness "
                     f"for the metrics; give {ax}hi > {ax}lo")


def _check_volume(lattice: dict) -> None:
    """lattice.volume within `VOLUME_FACTORS` of the lattice cell a^3."""
    v, a = lattice["volume"], lattice["spacing"]
    cell = a * a * a  # not a ** 3, which raises OverflowError past 1e308
    lo, hi = VOLUME_FACTORS
    if v is not None and not lo * cell <= v <= hi * cell:
        raise SceneError(f"scene field 'lattice.volume' = {v!r}: the volume each node stands for must lie within "
                         f"{lo:g} to {hi:g} times the lattice cell spacing^3 = {cell:.4g} m^3; leave it out for "
                         "spacing^3")


def _check_speed(path: str, value: Any, speed: float) -> None:
    """Refuse a speed above `MAX_SPEED` (``value`` as the scene gives it)."""
    if speed > MAX_SPEED:
        raise SceneError(f"scene field '{path}' = {value!r}: a speed of {speed:.3g} m/s, above pdjax's limit of "
                         f"{MAX_SPEED:g} m/s (hypervelocity impacts reach about 1e4 m/s); a run this fast is "
                         "unstable from its first step, its numbers NaN; give the speed in m/s")


def _clamps(raw: dict) -> tuple:
    clamps_raw = raw.get("clamp", [])
    if isinstance(clamps_raw, dict):
        clamps_raw = [clamps_raw]
    if not isinstance(clamps_raw, list):
        raise SceneError(f"scene field 'clamp' must be a list of region tables ([[clamp]]), got {clamps_raw!r}")
    return tuple(region_from_table(f"clamp[{i}]", c) for i, c in enumerate(clamps_raw))


def _indenter(raw: dict, terms: dict) -> dict | None:
    """The [indenter] table checked for its shape, or None (then terms.indenter is switched off)."""
    indenter = None
    if "indenter" in raw:
        indenter = _section("indenter", raw["indenter"], SCHEMA["indenter"])
        need = {"sphere": ("radius", "center"), "plane": ("axis", "position", "side")}[indenter["shape"]]
        for key in need:
            if indenter[key] is None:
                raise SceneError(f"scene field 'indenter.{key}' is missing: a {indenter['shape']} indenter needs "
                                 f"{', '.join(need)}")
        for key in {"sphere": ("axis", "position", "side"), "plane": ("radius", "center")}[indenter["shape"]]:
            if indenter[key] is not None:
                raise SceneError(f"scene field 'indenter.{key}' does not apply to a {indenter['shape']} indenter")
        _check_speed("indenter.velocity", list(indenter["velocity"]), math.hypot(*indenter["velocity"]))
        if indenter["shape"] == "plane":
            v = indenter["velocity"]
            if any(v[d] != 0.0 for d in range(3) if d != AXES[indenter["axis"]]):
                raise SceneError(f"scene field 'indenter.velocity' = {list(v)}: a plane perpendicular to "
                                 f"{indenter['axis']} can only move along {indenter['axis']}")
    elif terms["indenter"] and "terms" in raw and raw["terms"].get("indenter") is True:
        raise SceneError("scene field 'terms.indenter' = true but the scene has no [indenter] table")
    if indenter is None:
        terms["indenter"] = False
    return indenter


def _velocities(raw: dict) -> list[dict]:
    vel_raw = raw.get("velocity", [])
    if isinstance(vel_raw, dict):
        vel_raw = [vel_raw]
    if not isinstance(vel_raw, list):
        raise SceneError(f"scene field 'velocity' must be a list of tables ([[velocity]]), got {vel_raw!r}")
    velocities = []
    for i, v in enumerate(vel_raw):
        v = _section(f"velocity[{i}]", v, SCHEMA["velocity"])
        need = ("value",) if v["kind"] == "set" else ("component", "vlo", "vhi", "axis", "lo", "hi")
        for key in need:
            if v[key] is None:
                raise SceneError(f"scene field 'velocity[{i}].{key}' is missing: a {v['kind']} needs {', '.join(need)}")
        if v["kind"] == "ramp" and not v["hi"] > v["lo"]:
            raise SceneError(f"scene field 'velocity[{i}].hi' = {v['hi']!r}: must be > lo = {v['lo']!r}")
        if v["kind"] == "set":
            _check_speed(f"velocity[{i}].value", list(v["value"]), math.hypot(*v["value"]))
        else:
            for key in ("vlo", "vhi"):
                _check_speed(f"velocity[{i}].{key}", v[key], abs(v[key]))
        velocities.append(v)
    return velocities


def _types_and_pairs(raw: dict) -> tuple[list, list]:
    types, pairs = [], []
    for i, t in enumerate(_table_list(raw, "types")):
        t = dict(t)
        ty = _check(f"types[{i}].type", "count", t.pop("type", None)) if "type" in t else None
        if ty is None:
            raise SceneError(f"scene field 'types[{i}].type' is missing: the node type (an integer >= 1) of the region")
        if ty > MAX_NODE_TYPE:
            raise SceneError(f"scene field 'types[{i}].type' = {ty!r}: node types are 1 to {MAX_NODE_TYPE} (pdjax "
                             "keeps a table of the coefficients of every pair of types); number them from 1")
        types.append((ty, region_from_table(f"types[{i}]", t)))
    for i, t in enumerate(_table_list(raw, "pair")):
        pairs.append(_section(f"pair[{i}]", t, SCHEMA["pair"]))
    return types, pairs


def _run(raw: dict) -> dict:
    run = _section("run", raw["run"], SCHEMA["run"])
    if run["arithmetic"] is None:
        run["arithmetic"] = "lammps" if run["dtype"] == "float64" else "displacement"
    elif run["arithmetic"] == "lammps" and run["dtype"] == "float32":
        raise SceneError("scene field 'run.arithmetic' = 'lammps': LAMMPS's arithmetic works on absolute positions, "
                         "whose float32 rounding (~1e-9 m here) swamps the displacements; use 'displacement' with "
                         "float32, or run.dtype = 'float64'")
    if run["steps"] > run["max_steps"]:
        raise SceneError(f"scene field 'run.steps' = {run['steps']!r}: more than run.max_steps = {run['max_steps']} "
                         f"({run['steps'] * run['dt']:.3g} s of simulated time); set run.max_steps to run this long")
    if run["output_every"] > run["steps"]:
        run["output_every"] = run["steps"]
    return run


def _output(raw: dict, run: dict) -> dict:
    output = _section("output", raw.get("output", {}), SCHEMA["output"])
    from pdjax.output.dump_columns import settings_error

    if (dump_error := settings_error(output["dump_columns"], output["dump_format"])) is not None:
        raise SceneError(dump_error)
    if output["dump_every"] is not None and output["dump_every"] % run["output_every"]:
        raise SceneError(f"scene field 'output.dump_every' = {output['dump_every']!r}: must be a multiple of "
                         f"run.output_every = {run['output_every']} (dump frames are written at output frames)")
    return output


def _table_list(raw: dict, key: str) -> list:
    items = raw.get(key, [])
    if isinstance(items, dict):
        items = [items]
    if not isinstance(items, list) or not all(isinstance(t, dict) for t in items):
        raise SceneError(f"scene field '{key}' must be a list of tables ([[{key}]]), got {items!r}")
    return items


def builtin_scenes() -> dict[str, str]:
    """Built-in scene names -> their one-line descriptions."""
    out = {}
    for f in sorted(resources.files("pdjax.scenes").iterdir(), key=lambda p: p.name):
        if f.name.endswith(".toml"):
            out[f.name[:-5]] = tomllib.loads(f.read_text()).get("description", "")
    return out


def load_raw(source: str | Path) -> dict:
    """The TOML table of a built-in scene name or a scene file."""
    from pdjax.paths import PathError, read_text

    if str(source).strip() == "":
        raise SceneError("scene: the name or path is empty; give a built-in scene (pdjax scenes) or a TOML file")
    p = Path(source)
    if p.suffix == ".toml" or p.exists():
        try:
            text = read_text(p, "scene file")
        except PathError as e:
            raise SceneError(str(e)) from None
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise SceneError(f"scene file {str(p)!r} is not valid TOML: {e}") from None
        except RecursionError:  # tomllib reads nested tables and arrays by recursion
            raise SceneError(f"scene file {str(p)!r}: its TOML nests tables or arrays too deeply to read (hundreds "
                             "of levels; a scene has a few: [[clamp]] tables holding lists of numbers)") from None
    names = builtin_scenes()
    if str(source) not in names:
        raise SceneError(f"no built-in scene {str(source)!r} and no such file; built-in scenes: {', '.join(names)}")
    return tomllib.loads(resources.files("pdjax.scenes").joinpath(f"{source}.toml").read_text())


def parse_override(item: str) -> tuple[list[str], Any]:
    """'run.steps=200' -> (['run', 'steps'], 200); values are TOML literals, bare words are strings."""
    if "=" not in item:
        raise SceneError(f"override {item!r}: expected key=value, e.g. run.steps=200")
    key, text = item.split("=", 1)
    keys = key.strip().split(".")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    except RecursionError:
        raise SceneError(f"override {key.strip()}: its value nests tables or arrays too deeply to read") from None
    return keys, value


def apply_overrides(raw: dict, overrides: list[str] | dict) -> dict:
    """Copy of ``raw`` with overrides applied: ['material.alpha=0.25'] or {'material.alpha': 0.25}.
    ``clamp.0.radius=...`` addresses the first [[clamp]] table."""
    raw = copy.deepcopy(raw)
    items = [parse_override(o) for o in overrides] if isinstance(overrides, list) else [(k.split("."), v) for k, v in overrides.items()]
    for keys, value in items:
        node = raw
        for i, k in enumerate(keys[:-1]):
            if isinstance(node, list):  # ASCII digits only: int() refuses '²' and reads '１' as 1
                if not (k.isascii() and k.isdecimal()) or int(k) >= len(node):
                    raise SceneError(f"override {'.'.join(keys)}: '{k}' is not an index of the {len(node)} entries")
                node = node[int(k)]
            else:
                node = node.setdefault(k, {})
                if not isinstance(node, (dict, list)):
                    raise SceneError(f"override {'.'.join(keys)}: '{'.'.join(keys[:i + 1])}' is a value "
                                     f"({node!r}), not a table, so it has no field '{keys[i + 1]}'")
        if isinstance(node, list):
            raise SceneError(f"override {'.'.join(keys)}: give an index and a field")
        node[keys[-1]] = value
    return raw


def load_scene(source: str | Path = "plate-impact", overrides: list[str] | dict | None = None) -> Scene:
    """Read and validate a scene (a built-in name or a TOML path), with optional overrides."""
    raw = load_raw(source)
    if overrides:
        raw = apply_overrides(raw, overrides)
    return scene_from_dict(raw)


def dumps_toml(table: dict) -> str:
    """Minimal TOML writer for scene tables (numbers, strings, booleans, lists, tables)."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v, ensure_ascii=False)  # JSON string escapes are valid TOML basic strings
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        raise TypeError(v)

    lines = [f"{k} = {val(v)}" for k, v in table.items() if not isinstance(v, dict) and not (isinstance(v, list) and v and isinstance(v[0], dict))]
    for k, v in table.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {val(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines += ["", f"[[{k}]]"] + [f"{kk} = {val(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


# --- the schema as a reference page: docs/scenes.md ---------------------------------------------------
SCHEMA_DOC_COMMAND = "python -m pdjax.scene > docs/scenes.md"

_KIND_TEXT = {"str": "string", "name": "plain name (no folders)", "bool": "true or false", "float": "number",
              "positive": "number > 0", "nonnegative": "number >= 0", "fraction": "number, 0 <= x < 1",
              "width": "number, 0 < x < 1", "count": "integer > 0", "count0": "integer >= 0",
              "count0|auto": 'integer >= 0 or "auto"', "floats": "list of numbers",
              "types": "two node types [I, J], integers >= 1", "steps": "list of step numbers (integers >= 0)"}


def _kind_markdown(kind: str) -> str:
    if kind.startswith("choice:"):
        return "one of " + ", ".join(f'`"{o}"`' for o in kind.split(":", 1)[1].split(","))
    if kind.startswith("floats:"):
        return f"{kind.split(':')[1]} numbers"
    return _KIND_TEXT[kind]


def default_markdown(default: Any) -> str:
    if default is REQUIRED:
        return "**required**"
    if default is None:
        return "(none)"
    if isinstance(default, bool):
        return f"`{'true' if default else 'false'}`"
    if isinstance(default, str):
        return f"`{json.dumps(default, ensure_ascii=False)}`"
    if isinstance(default, (list, tuple)):
        return "`[" + ", ".join(repr(v) for v in default) + "]`"
    return f"`{default!r}`"


def text_markdown(text: str) -> str:
    """``text`` in a Markdown table cell: ``|`` escaped, and ``<`` where it would open an HTML tag (<name>)."""
    import re

    return re.sub(r"<(?=[A-Za-z/!?])", "&lt;", text.replace("|", "\\|"))


def schema_markdown() -> str:
    """The scene schema (`SCHEMA`, `TOP`) as a Markdown reference: every table and field with its type or
    allowed values, default and description.  ``python -m pdjax.scene`` prints it; docs/scenes.md holds it."""
    lines = ["# Scene reference", "",
             f"*Generated from the schema in `pdjax/scene.py` (`pdjax.scene.schema_markdown`); do not edit, "
             f"regenerate with `{SCHEMA_DOC_COMMAND}`.*", "",
             "Every field of a scene file (TOML: `pdjax run SCENE.toml`, `pdjax.load_scene`), by table. A field "
             "left out takes its default; a **required** one must be given; a `[[table]]` is a list, one table "
             "per entry. `--set TABLE.FIELD=VALUE` overrides any field (`--set clamp.0.radius=0.003` for a list "
             "entry)."]
    tables = [("top level (no table)", TOP)] + [
        (f"[[{name}]]" if name in SECTIONS_LIST else f"[{name}]", fields) for name, fields in SCHEMA.items()]
    for title, fields in tables:
        lines += ["", f"## {title}", "", "| field | type | default | description |", "|---|---|---|---|"]
        for key, (kind, default, text) in fields.items():
            lines.append(f"| `{key}` | {text_markdown(_kind_markdown(kind))} | {default_markdown(default)} | "
                         f"{text_markdown(text)} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # python -m pdjax.scene: the package's own copy of this module, not this __main__ one
    from pdjax import scene as _scene

    print(_scene.schema_markdown(), end="")
