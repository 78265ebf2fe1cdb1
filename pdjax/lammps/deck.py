"""What a LAMMPS script is read into: one record per command kind (:class:`Command`, :class:`RegionDef`,
:class:`IndentFix`, :class:`DumpDef` ...) and :class:`LammpsDeck`, what the whole script sets up."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Union

import numpy as np

from pdjax.lammps.errors import LammpsInputError, FormulaError
from pdjax.lammps.formula import DEFAULT_TIMESTEP_SI, EvalContext, Variables
from pdjax.lattice import AXES, Region

# ==================================================================================================
# the deck
# ==================================================================================================

Value = Union[float, str]  # a number (m, m/s ...) or "v_name": an equal-style variable evaluated when used


@dataclass(frozen=True)
class Command:
    """One command of the script: its first line number, its words after substitution, and its source."""

    line: int
    name: str
    args: tuple[str, ...]
    source: str  # the command as written (comment removed, white space collapsed)
    file: str = ""  # the included file it comes from ("" for the script itself)
    order: int = 0  # position in the order of execution (loops and includes counted), for ordering events

    def brief(self, limit: int = 90) -> str:
        s = self.source
        return s if len(s) <= limit else s[: limit - 3] + "..."

    def where(self) -> str:
        """``line N``, or ``FILE line N`` for a command of an included file."""
        return f"{self.file} line {self.line}" if self.file else f"line {self.line}"


@dataclass(frozen=True)
class LatticeDef:
    style: str
    scale: float
    spacing: float  # xlattice = ylattice = zlattice for sc
    cmd: Command


@dataclass(frozen=True)
class RegionDef:
    """A region in box units (lattice units already scaled).  ``params``: block ``bounds`` (6 numbers,
    +-inf for INF); sphere ``center``, ``radius``; cylinder ``axis``, ``center`` (the two coordinates
    across the axis), ``radius``, ``lo``, ``hi``."""

    id: str
    style: str
    side: str
    units: str
    params: dict
    cmd: Command

    def to_region(self, finite_box: np.ndarray | None = None) -> Region:
        """As a pdjax Region; +-inf bounds become the faces of ``finite_box`` ([3, 2]) when given."""
        p = self.params

        def fin(v: float, d: int) -> float:
            if math.isfinite(v) or finite_box is None:
                return float(v)
            return float(finite_box[d, 0] if v < 0 else finite_box[d, 1])

        if self.style == "block":
            b = tuple(fin(v, k // 2) for k, v in enumerate(p["bounds"]))
            return Region(shape="block", side=self.side, bounds=b)
        if self.style == "sphere":
            return Region(shape="sphere", side=self.side, center=tuple(p["center"]), radius=p["radius"])
        ax = AXES[p["axis"]]
        return Region(shape="cylinder", side=self.side, axis=p["axis"], center=tuple(p["center"]),
                      radius=p["radius"], lo=fin(p["lo"], ax), hi=fin(p["hi"], ax))


@dataclass(frozen=True)
class BoxDef:
    """``create_box``: the number of atom types and LAMMPS's box, [3, 2] metres (shrink-wrapped faces
    lie 1e-4 box lengths beyond the region, as LAMMPS puts them)."""

    ntypes: int
    region_id: str
    bounds: tuple[tuple[float, float], ...]
    cmd: Command


@dataclass(frozen=True)
class CreateAtoms:
    type: int
    region_id: str | None  # None: create_atoms TYPE box
    cmd: Command


@dataclass(frozen=True)
class GroupDef:
    id: str
    region_id: str
    cmd: Command


@dataclass(frozen=True)
class SetCommand:
    """``set group|region|type ID keyword value``; keyword is density, volume or type."""

    selector: str
    selector_id: str
    keyword: str
    value: float
    cmd: Command


@dataclass(frozen=True)
class PairCoeff:
    c: float
    horizon: float
    s00: float
    alpha: float
    cmd: Command

    def values(self) -> tuple[float, float, float, float]:
        return (self.c, self.horizon, self.s00, self.alpha)


@dataclass(frozen=True)
class VelocityCommand:
    """``velocity GROUP set vx vy vz`` (None: NULL, not set) or ``velocity GROUP ramp``; box units."""

    group: str
    style: str
    values: tuple[float | None, ...]  # set: vx vy vz; ramp: vlo vhi clo chi
    ramp: tuple[str, str] | None  # ramp: (velocity component, coordinate)
    sum: bool
    cmd: Command


@dataclass(frozen=True)
class FixDef:
    id: str
    group: str
    style: str
    cmd: Command


@dataclass(frozen=True)
class IndentFix(FixDef):
    """``fix ID GROUP indent K sphere|cylinder|plane ...``.  Numbers are in box units (scaled when
    ``units lattice``); ``v_name`` arguments are evaluated each step, unscaled (fix indent manual)."""

    K: float = 0.0
    geometry: str = "sphere"
    center: tuple[Value, ...] = ()  # sphere: x y z; cylinder: c1 c2; plane: pos
    radius: Value = 0.0
    axis: str | None = None  # cylinder or plane dimension
    plane_side: str | None = None  # plane: lo or hi
    side: str = "out"
    units: str = "lattice"
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)  # older LAMMPS's ``vel vx vy vz`` keyword


@dataclass(frozen=True)
class SetforceFix(FixDef):
    values: tuple[Value | None, ...] = ()  # fx fy fz; None for NULL


@dataclass(frozen=True)
class ComputeDef:
    id: str
    group: str
    style: str
    cmd: Command


@dataclass(frozen=True)
class DumpDef:
    """``dump ID GROUP custom N FILE columns...`` with what later ``dump_modify`` commands set."""

    id: str
    group: str
    style: str
    every: int
    file: str
    columns: tuple[str, ...]
    cmd: Command
    format_line: tuple[str, ...] | None = None  # dump_modify format line "..."
    format_int: str | None = None  # dump_modify format int F
    format_float: str | None = None  # dump_modify format float F
    format_columns: tuple[tuple[int, str], ...] = ()  # dump_modify format N F (N from 1)
    sort: str = "off"  # dump_modify sort off|id

    def formats(self) -> list[str] | None:
        """One C format per column as LAMMPS resolves them (column N, then int/float, then line, then
        LAMMPS's %d / %g), or None when no ``dump_modify format`` was given."""
        if self.format_line is None and self.format_int is None and self.format_float is None \
                and not self.format_columns:
            return None
        cols = dict(self.format_columns)
        out = []
        for k, c in enumerate(self.columns):
            is_int = c in ("id", "type")
            if k + 1 in cols:
                out.append(cols[k + 1])
            elif is_int and self.format_int is not None:
                out.append(self.format_int)
            elif not is_int and self.format_float is not None:
                out.append(self.format_float)
            elif self.format_line is not None and k < len(self.format_line):
                out.append(self.format_line[k])
            else:
                out.append("%d" if is_int else "%g")
        return out


@dataclass(frozen=True)
class RunCommand:
    """``run N [upto] [pre yes|no] [post yes|no]``: ``steps`` steps from step ``start``."""

    steps: int
    cmd: Command
    start: int = 0
    pre: bool = True  # pre no: a later run skips LAMMPS's set-up (no forces recomputed)


@dataclass(frozen=True)
class DisplaceCommand:
    """``displace_atoms GROUP move dx dy dz``, in box units (lattice units already scaled)."""

    group: str
    delta: tuple[float, float, float]
    cmd: Command


@dataclass
class LammpsDeck:
    """What a LAMMPS script sets up, command by command (see the module docstring).

    Lengths are metres (lattice units already scaled), times seconds.  ``commands`` holds every command
    in order.  ``variables`` is the variable table as it stands at the end of the script; equal-style
    ones stay formulas, evaluated by :meth:`evaluate` with a step number.
    """

    source: str
    commands: list[Command] = field(default_factory=list)
    units: str | None = None
    dimension: int = 3
    boundary: tuple[str, str, str] = ("pp", "pp", "pp")  # LAMMPS default p p p; lo/hi style per dimension
    atom_style: str | None = None
    atom_modify: list[Command] = field(default_factory=list)
    neighbor: tuple[float, str] | None = None
    neigh_modify: list[tuple[str, ...]] = field(default_factory=list)
    lattice: LatticeDef | None = None
    regions: dict[str, RegionDef] = field(default_factory=dict)
    box: BoxDef | None = None
    creates: list[CreateAtoms] = field(default_factory=list)
    groups: list[GroupDef] = field(default_factory=list)
    sets: list[SetCommand] = field(default_factory=list)
    pair_style: Command | None = None
    pair_coeffs: dict[tuple[int, int], PairCoeff] = field(default_factory=dict)
    velocities: list[VelocityCommand] = field(default_factory=list)
    fixes: dict[str, FixDef] = field(default_factory=dict)
    computes: dict[str, ComputeDef] = field(default_factory=dict)
    timestep: float = DEFAULT_TIMESTEP_SI
    timestep_cmd: Command | None = None
    thermo_every: int = 0  # LAMMPS default: thermo output on the first and last step only
    thermo_style: tuple[str, ...] | None = None
    dumps: dict[str, DumpDef] = field(default_factory=dict)
    runs: list[RunCommand] = field(default_factory=list)
    displaces: list[DisplaceCommand] = field(default_factory=list)
    variables: Variables = field(default_factory=Variables)
    notes: list[str] = field(default_factory=list)  # remarks of the last conversion (LAMMPS defaults used ...)
    # commands read but not acted on (log, info, write_restart ...): one line each, naming the command and its line
    notices: list[str] = field(default_factory=list)
    # the text of each ``print`` (variables substituted as LAMMPS would at that point), with the number of
    # run commands before it: pdjax prints them after reading, so those after a run come early
    printed: list[tuple[int, str]] = field(default_factory=list)
    at_last_run: dict | None = None  # fixes, dumps ... as the last run command found them

    # convenience views ---------------------------------------------------------------------------------
    @property
    def lattice_spacing(self) -> float | None:
        return self.lattice.spacing if self.lattice else None

    @property
    def run_steps(self) -> int:
        return sum(r.steps for r in self.runs)

    def _uniform(self, keyword: str) -> float | None:
        vals = [s.value for s in self.sets if s.keyword == keyword and s.selector == "group" and s.selector_id == "all"]
        return vals[-1] if vals else None

    @property
    def density(self) -> float | None:
        """The last ``set group all density`` value (None if there is none)."""
        return self._uniform("density")

    @property
    def volume(self) -> float | None:
        """The last ``set group all volume`` value (None if there is none)."""
        return self._uniform("volume")

    def context(self, step: int = 0) -> EvalContext:
        return EvalContext(step=step, dt=self.timestep, box=self.box is not None, lattice=self.lattice_spacing)

    def evaluate(self, value: Value, step: int = 0) -> float:
        """A fix argument (number or ``v_name``) or a variable name at ``step`` with the deck's timestep."""
        if isinstance(value, (int, float)):
            return float(value)
        name = value[2:] if value.startswith("v_") else value
        try:
            return self.variables.evaluate(name, self.context(step))
        except FormulaError as e:
            raise LammpsInputError(f"{self.source}: evaluating {value} at step {step}: {e}") from None

    def indenter_center(self, fix: IndentFix, step: int) -> tuple[float, ...]:
        """The centre of a sphere indenter (or a plane's position) at ``step``: its variables evaluated as
        LAMMPS does each step, plus step * dt * vel for the older ``vel`` keyword (runs start at step 0)."""
        vel = fix.vel if fix.geometry == "sphere" else (fix.vel["xyz".index(fix.axis)],) if fix.axis else ()
        return tuple(self.evaluate(v, step) + step * self.timestep * w for v, w in zip(fix.center, vel or (0.0,) * 3))
