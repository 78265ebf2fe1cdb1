"""A LAMMPS deck as a pdjax scene: :func:`deck_to_scene_dict` replays the atom set-up (create_atoms, group,
set, velocity, displace_atoms) on the lattice points in script order and writes the scene table (the TOML
schema of :mod:`pdjax.scene`), or raises one :class:`~pdjax.lammps.errors.LammpsInputError` listing every
command pdjax cannot run yet; :func:`scene_from_deck` and :func:`load_lammps_script` validate it as a
:class:`~pdjax.scene.Scene`."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pdjax.lammps.deck import (
    Command,
    CreateAtoms,
    GroupDef,
    IndentFix,
    LammpsDeck,
    PairCoeff,
    RegionDef,
    RunCommand,
    SetCommand,
    SetforceFix,
    Value,
    VelocityCommand,
)
from pdjax.lammps.errors import LammpsInputError
from pdjax.lammps.formula import Variable
from pdjax.lammps.reader import IGNORED_COMMANDS, parse_lammps_script
from pdjax.lattice import AXES, Region, RegionTooLarge, fill
from pdjax.scene import (
    Scene,
    SceneError,
    VelocitySection,
    apply_overrides,
    region_from_table,
    scene_from_dict,
)
from pdjax.scene_setup import velocity_field

# LAMMPS defaults used here (create_atoms of atom_style peri gives density ("mass") 1 and volume 1 until `set`
# changes them, checked with LAMMPS).
DEFAULT_DENSITY = 1.0
DEFAULT_VOLUME = 1.0
_TOL = 1e-9  # geometric tolerance in lattice spacings, as pdjax.lattice

# Commands that may stand between two run commands: they change neither the physics nor the output frames.
_BETWEEN_RUNS = frozenset(set(IGNORED_COMMANDS) | {"variable", "print", "label", "jump", "next", "if", "include", "region",
                                           "group", "compute", "neighbor", "neigh_modify", "atom_modify", "run",
                                           "run_style"})
_DUMP_COLUMNS = ("id", "type", "mass", "x", "y", "z", "xu", "yu", "zu", "vx", "vy", "vz", "fx", "fy", "fz")


# ==================================================================================================
# conversion to a pdjax scene
# ==================================================================================================

class _Issues:
    """Collects what a conversion cannot do, command by command."""

    def __init__(self, deck: LammpsDeck):
        self.deck = deck
        self.items: list[tuple[int | None, str, str]] = []
        self._where: list[tuple[int, str]] = []  # (execution order, "line N" or "FILE line N") of each item

    def add(self, cmd: Command | None, reason: str) -> None:
        if any(it == (cmd.line if cmd else None, cmd.brief() if cmd else "", reason) for it in self.items):
            return  # a command repeated by a loop is reported once
        self.items.append((cmd.line if cmd else None, cmd.brief() if cmd else "", reason))
        self._where.append((cmd.order if cmd else 1 << 60, cmd.where() if cmd else ""))

    def fatal(self, cmd: Command | None, reason: str) -> LammpsInputError:
        self.add(cmd, reason)
        return self.error()

    def error(self) -> LammpsInputError:
        order = sorted(range(len(self.items)), key=lambda k: self._where[k][0])
        items = [self.items[k] for k in order]
        lines = [f"{self._where[k][1]} ({self.items[k][1]}): {self.items[k][2]}" if self.items[k][0] is not None
                 else self.items[k][2] for k in order]
        src = self.deck.source
        if len(lines) == 1:
            msg = f"{src} {lines[0]}" if lines[0].startswith("line ") else f"{src}: {lines[0]}"
        else:
            msg = f"{src}: {len(lines)} commands pdjax cannot run yet:\n  " + "\n  ".join(lines)
        first = items[0]
        return LammpsInputError(msg, line=first[0], command=first[1].split()[0] if first[1] else None, issues=items)


def _target_region(deck: LammpsDeck, create: CreateAtoms, issues: _Issues) -> tuple[Region, np.ndarray]:
    """The pdjax target region and its nodes: lattice points of the create_atoms region inside LAMMPS's box
    (lower faces included; upper faces included only when shrink-wrapped, 's', whose box lies 1e-4 box
    lengths beyond the region: LAMMPS creates atoms with lo <= x < hi)."""
    a = deck.lattice.spacing
    box = np.asarray(deck.box.bounds, dtype=float)
    tol = _TOL * a
    if create.region_id is None:
        rdef = deck.regions[deck.box.region_id]
        if rdef.style != "block":
            raise issues.fatal(create.cmd, "not supported yet: create_atoms box with a non-block create_box region; "
                                           "use create_atoms TYPE region ID")
    else:
        rdef = deck.regions[create.region_id]
    if rdef.side != "in":
        raise issues.fatal(create.cmd, f"not supported yet: region {rdef.id} has side out; the target must be the "
                                       "inside of a region")

    def in_box(x: np.ndarray) -> np.ndarray:
        return np.all((x >= box[:, 0] - tol) & (x < box[:, 1] - tol), axis=1)

    def last_plane_below(hi: float) -> float:  # the highest lattice plane strictly inside hi
        k = math.ceil(hi / a - _TOL) - 1
        return k * a

    region = rdef.to_region(finite_box=box)
    if create.region_id is None:
        region = Region(shape="block", bounds=tuple(box.ravel()))
    try:
        x = fill(region, a)
    except RegionTooLarge as e:  # before any array of that size exists
        raise issues.fatal(create.cmd, f"region {rdef.id}: {e}") from None
    except ValueError:
        raise issues.fatal(create.cmd, f"region {rdef.id} holds no lattice point of spacing {a}") from None
    if not in_box(x).all():
        if region.shape == "block":
            b = np.asarray(region.bounds, dtype=float).reshape(3, 2)
            b[:, 0] = np.maximum(b[:, 0], box[:, 0])
            b[:, 1] = np.minimum(b[:, 1], np.array([last_plane_below(box[d, 1]) for d in range(3)]))
            region = Region(shape="block", bounds=tuple(float(v) for v in b.ravel()))
        elif region.shape == "cylinder":
            ax = AXES[region.axis]
            region = Region(shape="cylinder", axis=region.axis, center=region.center, radius=region.radius,
                            lo=max(region.lo, float(box[ax, 0])), hi=min(region.hi, last_plane_below(box[ax, 1])))
        try:
            x = fill(region, a)
        except RegionTooLarge as e:
            raise issues.fatal(create.cmd, f"region {rdef.id}: {e}") from None
        except ValueError:
            raise issues.fatal(create.cmd, f"region {rdef.id} holds no lattice point inside the box") from None
        if not in_box(x).all():
            raise issues.fatal(create.cmd, f"not supported yet: region {rdef.id} reaches outside the simulation box "
                                           "(or onto an upper f/m box face), where LAMMPS creates no atoms")
    return region, x


def _region_table(r: Region) -> dict:
    t: dict[str, Any] = {"shape": r.shape}
    if r.side != "in":
        t["side"] = r.side
    if r.shape == "block":
        t["bounds"] = list(r.bounds)
    elif r.shape == "sphere":
        t["center"], t["radius"] = list(r.center), r.radius
    else:
        t.update(axis=r.axis, center=list(r.center), radius=r.radius, lo=r.lo, hi=r.hi)
    return t


def _tidy(v: float) -> float:
    """``v`` rounded to 12 significant digits when that changes it by round-off only (<= 1e-12 relative)."""
    r = float(f"{v:.12g}")
    return r if abs(r - v) <= 1e-12 * abs(v) else v


@dataclass
class _Atoms:
    """The atoms of a deck after replaying its set-up commands in script order."""

    x: np.ndarray  # [n, 3] lattice points, create_atoms order (displace_atoms applied)
    types: np.ndarray
    density: np.ndarray
    volume: np.ndarray
    groups: dict[str, np.ndarray]  # group ID -> mask
    group_regions: dict[str, list[RegionDef]]  # the regions that put atoms into each group
    density_set: bool = False
    volume_set: bool = False
    velocities: list = field(default_factory=list)  # [[velocity]] tables, in script order
    velocity_cmds: list = field(default_factory=list)  # the command of each table
    v: np.ndarray | None = None  # [n, 3] the velocities LAMMPS gives the atoms
    group_velocity: list = field(default_factory=list)  # velocity commands the tables cannot state one to one

    def covers_all(self, gid: str) -> bool:
        return gid == "all" or bool(self.groups.get(gid, np.zeros(len(self.x), bool)).all())


def _replay(d: LammpsDeck, create: CreateAtoms, x: np.ndarray, issues: _Issues) -> _Atoms:
    """Apply create_atoms, group, set and velocity in script order: a group or ``set`` before create_atoms
    holds or changes no atom, as in LAMMPS (groups are static: their atoms are fixed when defined)."""
    n, a = len(x), d.lattice.spacing
    at = _Atoms(x=x, types=np.zeros(n, dtype=int), density=np.full(n, DEFAULT_DENSITY),
                volume=np.full(n, DEFAULT_VOLUME), groups={}, group_regions={}, v=np.zeros((n, 3)))
    exists = False
    none = np.zeros(n, bool)

    def mask_of(kind: str, ident: str) -> np.ndarray:
        if not exists:
            return none
        if kind == "group":
            return np.ones(n, bool) if ident == "all" else at.groups.get(ident, none)
        if kind == "region":
            return d.regions[ident].to_region().inside(x, a)
        lo, _, hi = ident.partition("*") if "*" in ident else (ident, "", ident)
        return (at.types >= (int(lo) if lo else 1)) & (at.types <= (int(hi) if hi else d.box.ntypes))

    events: list[Any] = [create, *d.groups, *d.sets, *d.velocities]
    for ev in sorted(events, key=lambda e: e.cmd.order):
        if isinstance(ev, CreateAtoms):
            at.types[:] = ev.type
            exists = True
        elif isinstance(ev, GroupDef):
            at.groups[ev.id] = at.groups.get(ev.id, none) | mask_of("region", ev.region_id)
            if exists:
                at.group_regions.setdefault(ev.id, []).append(d.regions[ev.region_id])
        elif isinstance(ev, SetCommand):
            m = mask_of(ev.selector, ev.selector_id)
            if ev.keyword == "type":
                at.types[m] = int(ev.value)
            elif ev.keyword == "density":
                at.density[m] = ev.value
                at.density_set |= bool(m.any())
            else:
                at.volume[m] = ev.value
                at.volume_set |= bool(m.any())
        elif isinstance(ev, VelocityCommand) and mask_of("group", ev.group).any():
            m = mask_of("group", ev.group)
            if ev.style == "ramp":
                vlo, vhi, clo, chi = ev.values
                table = {"kind": "ramp", "component": ev.ramp[0][1], "vlo": vlo, "vhi": vhi, "axis": ev.ramp[1],
                         "lo": clo, "hi": chi, "sum": ev.sum}
                c = AXES[table["component"]]
                ramp = velocity_field(_velocity_sections([{**table, "sum": False}]), x[m])[:, c]
                at.v[m, c] = at.v[m, c] + ramp if ev.sum else ramp
            else:
                table = {"kind": "set", "value": [0.0 if v is None else float(v) for v in ev.values], "sum": ev.sum}
                for c, val in enumerate(ev.values):
                    if val is not None:
                        at.v[m, c] = at.v[m, c] + val if ev.sum else val
            if not m.all() or (ev.style == "set" and None in ev.values):
                at.group_velocity.append(ev.cmd)
            elif table["kind"] == "ramp" or at.velocities or any(v != 0.0 for v in table["value"]):
                at.velocities.append(table)  # (a first all-zero set changes nothing)
                at.velocity_cmds.append(ev.cmd)
    if at.group_velocity:
        tables = _plane_velocity_tables(at.v, x, a)
        if tables is None:
            cmd = at.group_velocity[0]
            issues.add(cmd, f"not supported yet: velocity on group {cmd.args[0]} (or with NULL components): "
                            "pdjax's [[velocity]] tables act on every node, so such velocities can be stated only "
                            "when each velocity component depends on one coordinate (a group of whole lattice "
                            "planes, such as a slab)")
        else:
            at.velocities, at.velocity_cmds = tables, [at.group_velocity[-1]] * len(tables)
    return at


def _velocity_sections(tables: list[dict]) -> list[VelocitySection]:
    """The [[velocity]] tables this converter writes (raw dicts, fields left out take their defaults) as
    the typed tables `velocity_field` reads."""
    return [VelocitySection(**t) for t in tables]


def _plane_velocity_tables(v: np.ndarray, x: np.ndarray, a: float, limit: int = 64) -> list[dict] | None:
    """[[velocity]] tables that give every node its velocity ``v`` when each component is constant on the
    lattice planes across one axis: a ``set`` of the lowest planes' values, then for each change between
    two neighbouring planes a ramp (sum yes) from 0 to the change between them, where no node lies, which
    acts as a step.  None when ``v`` is not of that form or needs more than ``limit`` steps."""
    if not np.any(v):
        return []
    base = np.zeros(3)
    steps: list[dict] = []
    for c in range(3):
        col = v[:, c]
        if not np.any(col):
            continue
        for ax in range(3):
            k = np.rint(x[:, ax] / a).astype(np.int64)
            planes, inv = np.unique(k, return_inverse=True)
            vals = np.zeros(len(planes))
            vals[inv] = col
            if np.array_equal(vals[inv], col):
                break
        else:
            return None
        base[c] = vals[0]
        for j in np.nonzero(np.diff(vals))[0]:
            gap = (planes[j + 1] - planes[j]) * a
            steps.append({"kind": "ramp", "component": "xyz"[c], "vlo": 0.0, "vhi": float(vals[j + 1] - vals[j]),
                          "axis": "xyz"[ax], "lo": float(planes[j] * a + 0.25 * gap),
                          "hi": float(planes[j] * a + 0.75 * gap), "sum": True})
    if len(steps) > limit:
        return None
    tables = [{"kind": "set", "value": [float(b) for b in base], "sum": False}, *steps]
    scale = float(np.abs(v).max())
    if not np.allclose(velocity_field(_velocity_sections(tables), x), v, rtol=0.0, atol=1e-14 * scale):
        return None
    return tables


def _material(d: LammpsDeck, at: _Atoms, issues: _Issues, notes: list[str]) -> PairCoeff | None:
    """The one set of pair coefficients of the atom types present, or None (issues say why)."""
    present = sorted(set(at.types.tolist()))
    coeffs: dict[tuple[int, int], PairCoeff] = {}
    for i in present:
        for j in present:
            if j >= i:
                if (i, j) in d.pair_coeffs:
                    coeffs[(i, j)] = d.pair_coeffs[(i, j)]
                else:
                    issues.add(d.pair_style, f"pair coefficients for types {i} {j} are not set (LAMMPS: all pair "
                                             "coeffs are not set)")
    for arr, name, was_set in ((at.density, "density", at.density_set), (at.volume, "volume", at.volume_set)):
        if not np.all(arr == arr[0]):
            cmds = [s.cmd for s in d.sets if s.keyword == name]
            issues.add(cmds[-1] if cmds else None, f"not supported yet: the {name} differs between nodes "
                                                   f"({np.unique(arr).tolist()[:4]}); pdjax has one {name}")
        elif not was_set:
            default = DEFAULT_DENSITY if name == "density" else DEFAULT_VOLUME
            notes.append(f"no set ... {name} reaches the atoms: LAMMPS's default {name} {default} is used")
    if not coeffs:
        return None, []
    ref = coeffs[min(coeffs)]
    pairs = [{"types": [i, j], "micromodulus": pc.c, "horizon": pc.horizon, "s00": pc.s00, "alpha": pc.alpha}
             for (i, j), pc in sorted(coeffs.items()) if pc.values() != ref.values()]
    return ref, pairs


def _types_by_regions(tables: list[tuple[int, Region]], x: np.ndarray, a: float) -> np.ndarray:
    t = np.ones(len(x), dtype=int)
    for ty, r in tables:
        t[r.inside(x, a)] = ty
    return t


def _type_regions(d: LammpsDeck, create: CreateAtoms, at: _Atoms, finite_box: np.ndarray) -> list[dict]:
    """[[types]] tables that give every node its replayed type: create_atoms's type over the target, then
    every ``set region R type T`` (and ``set group G type T`` over G's regions) in script order; when those
    do not reproduce the replayed types (``set type``, a group of another time), one block per run of
    nodes of one type along x."""
    a = d.lattice.spacing
    x = at.x
    out: list[tuple[int, Region]] = []
    if create.type != 1:
        out.append((create.type, Region(shape="block", bounds=tuple(finite_box.ravel()))))
    for s in sorted(d.sets, key=lambda s: s.cmd.order):
        if s.keyword != "type" or s.cmd.order < create.cmd.order:
            continue
        if s.selector == "region":
            out.append((int(s.value), d.regions[s.selector_id].to_region(finite_box=finite_box)))
        elif s.selector == "group" and s.selector_id == "all":
            out.append((int(s.value), Region(shape="block", bounds=tuple(finite_box.ravel()))))
        elif s.selector == "group":
            out += [(int(s.value), r.to_region(finite_box=finite_box)) for r in at.group_regions.get(s.selector_id, [])]
        else:
            out = []
            break
    if not out or not np.array_equal(_types_by_regions(out, x, a), at.types):
        ijk = np.rint(x / a).astype(np.int64)
        order = np.lexsort((ijk[:, 0], ijk[:, 1], ijk[:, 2]))
        t, ijk = at.types[order], ijk[order]
        new_run = np.ones(len(t), bool)
        new_run[1:] = (t[1:] != t[:-1]) | np.any(ijk[1:, 1:] != ijk[:-1, 1:], axis=1)
        starts = np.nonzero(new_run)[0]
        ends = np.append(starts[1:], len(t)) - 1
        out = []
        for s0, s1 in zip(starts, ends):
            if t[s0] != 1:
                i0, i1, (j, k) = ijk[s0, 0], ijk[s1, 0], ijk[s0, 1:]
                out.append((int(t[s0]), Region(shape="block", bounds=(
                    (i0 - 0.5) * a, (i1 + 0.5) * a, (j - 0.5) * a, (j + 0.5) * a, (k - 0.5) * a, (k + 0.5) * a))))
    return [{"type": ty, **_region_table(r)} for ty, r in out]


def _fixes(d: LammpsDeck, at: _Atoms, run: RunCommand, finite_box: np.ndarray, issues: _Issues,
           notes: list[str]) -> tuple[dict | None, list[dict]]:
    """The [indenter] table (or None) and the [[clamp]] tables of the fixes."""
    nve = [f for f in d.fixes.values() if f.style == "nve"]
    if not nve:
        issues.add(run.cmd, "not supported yet: no fix nve (LAMMPS would not move any atom)")
    for f in nve:
        if not at.covers_all(f.group):
            issues.add(f.cmd, f"not supported yet: fix nve on group {f.group}, not on every node")
    for f in nve[1:]:
        issues.add(f.cmd, "not supported yet: a second fix nve (LAMMPS would integrate those atoms twice)")
    order = list(d.fixes)
    indents = [f for f in d.fixes.values() if isinstance(f, IndentFix)]
    for f in indents[1:]:
        issues.add(f.cmd, "not supported yet: more than one fix indent")
    indenter = _indenter(d, indents[0], run.steps, at.covers_all, issues) if indents else None
    clamps: list[dict] = []
    for f in d.fixes.values():
        if not isinstance(f, SetforceFix):
            continue
        if any(v != 0.0 for v in f.values):
            issues.add(f.cmd, "not supported yet: fix setforce with components other than 0 0 0 (pdjax clamps "
                              "nodes: zero velocity, forces ignored)")
        elif f.group == "all":
            issues.add(f.cmd, "not supported yet: fix setforce 0 0 0 on all atoms (nothing would move)")
        elif not at.groups.get(f.group, np.zeros(1, bool)).any():
            notes.append(f"fix {f.id} setforce acts on group {f.group}, which holds no atom (it was defined "
                         "before create_atoms or its regions hold no node)")
        elif indents and order.index(f.id) < order.index(indents[0].id):
            issues.add(f.cmd, f"not supported yet: fix setforce before fix indent {indents[0].id}: LAMMPS applies "
                              "them in order, so the indenter still pushes the setforce atoms; define fix indent first")
        else:
            clamps += [_region_table(r.to_region(finite_box=finite_box)) for r in at.group_regions[f.group]]
    return indenter, clamps


DEFAULT_DUMP_COLUMNS = ("id", "type", "x", "y", "z")  # + c_ID of a damage/atom compute: pdjax's default dump


def _output(d: LammpsDeck, at: _Atoms, steps: int, issues: _Issues, notes: list[str]) -> tuple[dict, int]:
    """The [output] table (a dump, its columns, format and interval) and the steps per output frame
    (thermo N, or the greatest common divisor of thermo N and the dump's N, so that every dump step ends
    a frame)."""
    output: dict[str, Any] = {}
    every = d.thermo_every if d.thermo_every > 0 else steps
    dumps = list(d.dumps.values())
    for dp in dumps[1:]:
        issues.add(dp.cmd, "not supported yet: more than one dump")
    if not dumps:
        return output, every
    dp = dumps[0]
    damage_ids = {c.id for c in d.computes.values() if c.style == "damage/atom"}
    cols = dp.columns
    bad = [c for c in cols if c not in _DUMP_COLUMNS and not (c.startswith("c_") and c[2:] in damage_ids)]
    if dp.group != "all":
        issues.add(dp.cmd, "not supported yet: a dump of a group other than all")
    elif not cols:
        issues.add(dp.cmd, "not supported yet: a dump custom without columns")
    elif bad:
        issues.add(dp.cmd, f"not supported yet: dump column{'s' * (len(bad) > 1)} {' '.join(bad)}; pdjax's dump "
                           f"columns are {', '.join(_DUMP_COLUMNS)} and c_ID with ID a compute damage/atom "
                           f"({', '.join(sorted(damage_ids)) or 'none defined'}), in any order")
    elif any(ch in dp.file for ch in "*%"):
        issues.add(dp.cmd, "not supported yet: a dump file name with * or % (one file per step or processor)")
    else:
        output["dump"] = dp.file
        every = math.gcd(every, dp.every)
        if cols != (*DEFAULT_DUMP_COLUMNS, "c_damage"):
            output["dump_columns"] = " ".join(cols)
        if dp.every != every:
            output["dump_every"] = dp.every
        fmts = dp.formats()
        if fmts is not None:
            output["dump_format"] = " ".join(fmts)
        if dp.sort != "id":
            notes.append(f"dump {dp.id}: pdjax writes the atoms in id order (LAMMPS writes them in its memory order "
                         "unless dump_modify sort id)")
    return output, every


def _variable_deps(d: LammpsDeck, values: Sequence[Value]) -> list[Variable]:
    """The variables that fix arguments (``v_name``) use, directly or through other variables."""
    todo = [v[2:] for v in values if isinstance(v, str) and v.startswith("v_")]
    seen: dict[str, Variable] = {}
    while todo:
        name = todo.pop()
        if name in seen or name not in d.variables:
            continue
        var = d.variables[name]
        seen[name] = var
        if var.style == "equal":
            todo += re.findall(r"\bv_([A-Za-z0-9_]+)", var.value)
    return list(seen.values())


def _runs(d: LammpsDeck, issues: _Issues) -> RunCommand:
    """The run commands as one run of their summed steps; what stands between two of them must change
    neither the physics nor the output frames (pdjax runs them as one, as LAMMPS does when nothing
    changes: every run starts from the state the last one left)."""
    total = sum(r.steps for r in d.runs)
    moving = [r for r in d.runs if r.steps > 0]
    first, last = d.runs[0], d.runs[-1]
    if total == 0:
        issues.add(last.cmd, "not supported yet: run 0 only (pdjax runs at least one step)")
    if len(moving) > 1:
        lo, hi = moving[0].cmd.order, moving[-1].cmd.order
        thermo = {int(c.args[0]) for c in d.commands if c.name == "thermo" and c.order < hi and c.args}
        for c in d.commands:
            if lo < c.order < hi and c.name not in _BETWEEN_RUNS and not (c.name == "thermo" and len(thermo) == 1):
                issues.add(c, f"not supported yet: {c.name} between run commands ({moving[0].cmd.where()} and "
                              f"{moving[-1].cmd.where()}); pdjax runs the run commands as one run of "
                              f"{total} steps, so only commands that change neither the physics nor the output "
                              f"frames may stand between them ({', '.join(sorted(_BETWEEN_RUNS - {'run'}))})")
        for f in d.fixes.values():
            if isinstance(f, IndentFix):
                for var in _variable_deps(d, (*f.center, f.radius)):
                    if var.order > moving[0].cmd.order:
                        issues.add(f.cmd, f"not supported yet: variable {var.name}, which fix {f.id} indent uses, is "
                                          f"defined again at line {var.line}, after the first run")
                    elif var.style == "equal" and re.search(r"\belap(sed|long)\b", var.value):
                        issues.add(f.cmd, f"not supported yet: variable {var.name}, which fix {f.id} indent uses, "
                                          "reads elapsed or elaplong, which restart at every run")
    for c in d.commands:
        if c.order > last.cmd.order and c.name not in _BETWEEN_RUNS and c.name not in ("dump_modify", "thermo"):
            msg = f"{c.where()} ({c.brief()}): after the last run: it changes nothing pdjax runs"
            if msg not in d.notices:
                d.notices.append(msg)
    return RunCommand(total, moving[0].cmd if moving else first.cmd, 0)


def _displaced(d: LammpsDeck, create: CreateAtoms, region: Region, x: np.ndarray,
               issues: _Issues) -> tuple[Region, np.ndarray]:
    """The target after ``displace_atoms all move``: pdjax's nodes lie on its lattice, so a rigid
    translation is a shift of the target by whole lattice spacings, before any group, set or velocity."""
    a = d.lattice.spacing
    shift = np.zeros(3)
    for dc in d.displaces:
        if dc.cmd.order < create.cmd.order:
            continue  # no atom yet: nothing moves
        if dc.group != "all":
            issues.add(dc.cmd, f"not supported yet: displace_atoms of group {dc.group}: pdjax's nodes lie on one "
                               "lattice filling one region, so only displace_atoms all move is possible")
            continue
        k = np.asarray(dc.delta) / a
        if np.any(np.abs(k - np.rint(k)) > 1e-9):
            issues.add(dc.cmd, f"not supported yet: displace_atoms by {list(dc.delta)}, not a whole number of "
                               f"lattice spacings ({a}): pdjax's nodes lie on the lattice")
            continue
        after = [e.cmd for e in (*d.groups, *d.sets, *d.velocities) if create.cmd.order < e.cmd.order < dc.cmd.order]
        if after:
            issues.add(dc.cmd, f"not supported yet: displace_atoms after {after[0].name} at {after[0].where()}; put "
                               "it right after create_atoms")
            continue
        for dim in np.nonzero(np.rint(k))[0]:
            if "p" in d.boundary[dim] or any(face in "fm" for face in d.boundary[dim]):
                issues.add(dc.cmd, f"not supported yet: displace_atoms along {'xyz'[dim]} with boundary "
                                   f"{d.boundary[dim]}: only a shrink-wrapped (s) box follows the atoms")
        shift += np.rint(k) * a
    if not np.any(shift):
        return region, x
    r = region
    if r.shape == "block":
        b = np.asarray(r.bounds, dtype=float).reshape(3, 2) + shift[:, None]
        moved = Region(shape="block", side=r.side, bounds=tuple(float(v) for v in b.ravel()))
    elif r.shape == "sphere":
        moved = Region(shape="sphere", side=r.side, center=tuple(float(c + s) for c, s in zip(r.center, shift)),
                       radius=r.radius)
    else:
        ax = AXES[r.axis]
        across = [k for k in range(3) if k != ax]
        moved = Region(shape="cylinder", side=r.side, axis=r.axis, radius=r.radius,
                       center=tuple(float(c + shift[k]) for c, k in zip(r.center, across)),
                       lo=float(r.lo + shift[ax]), hi=float(r.hi + shift[ax]))
    return moved, x + shift


def _at_last_run(deck: LammpsDeck, issues: _Issues) -> LammpsDeck:
    """The deck as it stands at its last run command (what comes after it does not set up that run),
    or LammpsInputError when a command every scene needs is missing."""
    d = deck
    if deck.runs and deck.at_last_run is not None:
        last = deck.runs[-1].cmd.order
        d = replace(deck, **deck.at_last_run, **{k: [e for e in getattr(deck, k) if e.cmd.order < last] for k in
                                                 ("creates", "groups", "sets", "velocities", "displaces")})
    for missing, why in ((d.units is None, "no 'units si' command (LAMMPS's default is units lj, not supported)"),
                         (d.atom_style is None, "no 'atom_style peri' command"),
                         (d.box is None or d.lattice is None, "no lattice and create_box commands"),
                         (d.pair_style is None, "no 'pair_style peri/pmb' command"),
                         (not d.runs, "no run command"), (not d.creates, "no create_atoms command")):
        if missing:
            issues.add(None, f"the script has {why}")
    if issues.items:
        raise issues.error()
    return d


def _held_velocities(at, clamps: list, x: np.ndarray, a: float, issues: _Issues) -> None:
    """An issue when a node held by fix setforce 0 0 0 has a nonzero initial velocity (LAMMPS moves it
    at that velocity; pdjax holds it at rest)."""
    if not (at.velocities and clamps):
        return
    held = np.zeros(len(x), bool)
    for c in clamps:
        held |= region_from_table("clamp", c).inside(x, a)
    if np.any(velocity_field(_velocity_sections(at.velocities), x)[held]):
        issues.add(at.velocity_cmds[-1], "not supported yet: a nonzero initial velocity of nodes held by fix "
                                         "setforce 0 0 0 (LAMMPS moves them at it; pdjax holds them at rest)")


def deck_to_scene_dict(deck: LammpsDeck) -> dict:
    """The pdjax scene table for a deck, or LammpsInputError listing every command pdjax cannot run yet.

    The atom set-up is replayed on the lattice points in script order (create_atoms, group, set,
    velocity), so that groups and ``set`` see the atoms that exist at their line, as in LAMMPS.
    Several run commands become one run of their summed steps when nothing between them changes the
    physics or the output frames.  ``deck.notes`` receives remarks (LAMMPS defaults that were used, empty
    groups, f/m boundaries); ``deck.notices`` also lists the commands after the last run.
    """
    issues = _Issues(deck)
    d = _at_last_run(deck, issues)
    run = _runs(d, issues)
    for c in d.creates[1:]:
        issues.add(c.cmd, "not supported yet: more than one create_atoms command (pdjax has one target region)")
    a = d.lattice.spacing
    region, x = _target_region(d, d.creates[0], issues)
    region, x = _displaced(d, d.creates[0], region, x, issues)
    box = np.asarray(d.box.bounds, dtype=float)
    span = box[:, 1] - box[:, 0]
    lo_all, hi_all = np.minimum(box[:, 0], x.min(axis=0)), np.maximum(box[:, 1], x.max(axis=0))
    finite_box = np.stack([lo_all - span - a, hi_all + span + a], axis=1)  # beyond every atom, for INF
    notes: list[str] = []
    at = _replay(d, d.creates[0], x, issues)
    pc, pairs = _material(d, at, issues, notes)
    type_regions = _type_regions(d, d.creates[0], at, finite_box) if pairs or np.any(at.types != 1) else []
    indenter, clamps = _fixes(d, at, run, finite_box, issues, notes)
    _held_velocities(at, clamps, x, a, issues)
    output, every = _output(d, at, run.steps, issues, notes)
    if issues.items:
        raise issues.error()
    # LAMMPS sets up again at every later run (unless pre no): forces recomputed, bonds tested again
    setup_at = sorted({r.start for r in d.runs[1:] if r.pre and r.start < run.steps})
    if len(d.runs) > 1:
        notes.append(f"{len(d.runs)} run commands run as one run of {run.steps} steps, with LAMMPS's set-up of each "
                     f"later run repeated at step{'s' if len(setup_at) != 1 else ''} "
                     f"{', '.join(map(str, setup_at)) or '(none: pre no)'} (run.setup_at); pdjax's frames come every "
                     "run.output_every steps, at those steps and at the last")

    name = Path(d.source).name
    name = name[3:] if name.startswith("in.") else name[:-3] if name.endswith(".in") else name
    scene: dict[str, Any] = {
        "name": name or "lammps",
        "description": f"LAMMPS input script {d.source}, read by pdjax.lammps",
        "material": {"density": float(at.density[0]), "micromodulus": pc.c, "horizon": pc.horizon, "s00": pc.s00,
                     "alpha": pc.alpha},
        "lattice": {"spacing": a, "volume": float(at.volume[0])},
        "target": _region_table(region),
    }
    if type_regions:
        scene["types"] = type_regions
    if pairs:
        scene["pair"] = pairs
    if clamps:
        scene["clamp"] = clamps
    if at.velocities:
        scene["velocity"] = at.velocities
    if indenter:
        scene["indenter"] = indenter
    scene["run"] = {"dt": d.timestep, "steps": run.steps, "output_every": max(1, every)}
    if setup_at:
        scene["run"]["setup_at"] = setup_at
    if output:
        scene["output"] = output
    if any(face in "fm" for faces in d.boundary for face in faces):
        notes.append("boundary f/m: LAMMPS would stop the run if an atom left the box; pdjax has no box")
    deck.notes = notes
    return scene


def _indenter(d: LammpsDeck, f: IndentFix, steps: int, covers_all: Callable[[str], bool],
              issues: _Issues) -> dict | None:
    """The [indenter] table of a sphere or plane fix indent moving linearly in the step number."""
    if f.geometry not in ("sphere", "plane"):
        issues.add(f.cmd, f"not supported yet: fix indent {f.geometry} (pdjax's indenters are a sphere and a plane)")
        return None
    if f.geometry == "sphere" and f.side != "out":
        issues.add(f.cmd, "not supported yet: fix indent side in")
        return None
    if not covers_all(f.group):
        issues.add(f.cmd, f"not supported yet: fix indent on group {f.group}, not on every node")
        return None
    if f.K <= 0:
        issues.add(f.cmd, f"not supported yet: fix indent K = {f.K} (pdjax needs K > 0)")
        return None
    for v in (*f.center, f.radius):
        if isinstance(v, str):
            name = v[2:]
            if name not in d.variables or d.variables[name].style != "equal":
                issues.add(f.cmd, f"{v}: fix indent variables must be equal-style variables defined before the run")
                return None
    dt = d.timestep
    try:
        samples = sorted({0, 1, 2, steps // 2, steps})
        c = {k: np.array(d.indenter_center(f, k)) for k in samples}
        radii = {k: d.evaluate(f.radius, k) for k in samples}
    except LammpsInputError as e:
        issues.add(f.cmd, str(e))
        return None
    if len(set(radii.values())) != 1:
        issues.add(f.cmd, f"not supported yet: a fix indent radius that changes with the step ({radii})")
        return None
    radius = radii[0]
    if f.geometry == "plane":
        ax = "xyz".index(f.axis)
        n = max(samples)
        speed = (c[n][0] - c[0][0]) / (n * dt) if n > 0 else 0.0
        scale = abs(float(c[0][0])) + abs(float(c[n][0] - c[0][0])) + 1e-30
        if any(abs(c[k][0] - (c[0][0] + k * dt * speed)) > 1e-9 * scale for k in samples):
            issues.add(f.cmd, "not supported yet: a fix indent plane that does not move linearly in the step")
            return None
        vel = [0.0, 0.0, 0.0]
        vel[ax] = _tidy(float(speed))
        return {"shape": "plane", "stiffness": f.K, "axis": f.axis, "position": float(c[0][0]),
                "side": f.plane_side, "velocity": vel}
    if radius <= 0:
        issues.add(f.cmd, f"not supported yet: fix indent radius {radius} (pdjax needs R > 0)")
        return None
    n = max(samples)
    vel = (c[n] - c[0]) / (n * dt) if n > 0 else np.zeros(3)
    scale = float(np.max(np.abs(c[0]))) + float(np.max(np.abs(c[n] - c[0]))) + radius
    for k in samples:
        if np.max(np.abs(c[k] - (c[0] + k * dt * vel))) > 1e-9 * scale:
            issues.add(f.cmd, "not supported yet: an indenter centre that does not move linearly in the step "
                              f"(centre at steps 0, 1, 2: {[c[s].tolist() for s in (0, 1, 2) if s in c]}); pdjax's "
                              "indenter moves at constant velocity")
            return None
    return {"radius": radius, "stiffness": f.K, "center": [float(v) for v in c[0]],
            "velocity": [_tidy(float(v)) for v in vel]}


def scene_from_deck(deck: LammpsDeck, overrides: list[str] | dict | None = None) -> Scene:
    """Convert a deck and validate it as a pdjax scene (``overrides`` as in ``pdjax.scene.apply_overrides``,
    applied to the converted table); ``deck.notes`` then holds the conversion's remarks."""
    raw = deck_to_scene_dict(deck)
    if overrides:
        raw = apply_overrides(raw, overrides)
    try:
        return scene_from_dict(raw)
    except LammpsInputError:
        raise
    except SceneError as e:
        raise LammpsInputError(f"{deck.source}: the converted scene is not valid: {e}") from None


def load_lammps_script(path: str | Path, overrides: list[str] | dict | None = None) -> Scene:
    """Read a LAMMPS input script, convert it and validate it as a pdjax scene (``overrides`` as in
    ``pdjax.scene.apply_overrides``, applied to the converted table)."""
    return scene_from_deck(parse_lammps_script(path), overrides)
