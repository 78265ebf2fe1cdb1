"""The LAMMPS command reader: executes a script's commands in order (variables, ``include``,
``label``/``jump``/``next`` loops, ``if``, every supported command's checks) into a
:class:`~pdjax.lammps.deck.LammpsDeck`: :func:`parse_lammps_script` and :func:`parse_lammps_text`.
:data:`SUPPORTED_COMMANDS` lists the commands it reads, :data:`IGNORED_COMMANDS` those it accepts with a
notice."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from pdjax.lammps.deck import (
    BoxDef,
    Command,
    ComputeDef,
    CreateAtoms,
    DisplaceCommand,
    DumpDef,
    FixDef,
    GroupDef,
    IndentFix,
    LammpsDeck,
    LatticeDef,
    PairCoeff,
    RegionDef,
    RunCommand,
    SetCommand,
    SetforceFix,
    Value,
    VelocityCommand,
)
from pdjax.lammps.errors import LammpsInputError, FormulaError
from pdjax.lammps.formula import EvalContext, LoopValues
from pdjax.lammps.script import (
    BOM,
    logical_lines,
    split_words,
    strip_comment,
    substitute,
    read_script,
    read_special,
)
from pdjax.lattice import AXES

_SHRINK_SMALL = 1.0e-4  # create_box expands shrink-wrapped ('s') box faces by 1e-4 of the box length

SUPPORTED_FIX_STYLES = ("indent", "nve", "setforce")
SUPPORTED_REGION_STYLES = ("block", "cylinder", "sphere")
SUPPORTED_VARIABLE_STYLES = ("delete", "equal", "index", "loop", "string")


# ==================================================================================================
# the reader
# ==================================================================================================

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_INT = re.compile(r"[+-]?\d+")
_NAME = re.compile(r"[A-Za-z0-9_]+")


# A loop is executed pass by pass, as LAMMPS reads it, and every command executed is kept (the deck's
# record, about 1 kB and 50 us each): a loop of 100 000 passes of five commands (2.5 M steps of run 25)
# reads in about 30 s and 0.5 GB.  Past _MAX_COMMANDS in all reading would take many minutes and gigabytes,
# so it stops; _MAX_WITHOUT_NEXT commands with no next in between can only be a loop that never ends.
_MAX_COMMANDS = 1_000_000
_MAX_WITHOUT_NEXT = 200_000
_MAX_INCLUDE_DEPTH = 32

# Commands read and not acted on, with the notice that says why (pdjax has no such output or setting).
_IGNORED: dict[str, str] = {
    "log": "pdjax writes no LAMMPS log file (its run summary goes to the screen, its frames to the H5 file)",
    "echo": "pdjax does not echo the script's commands",
    "info": "pdjax prints no LAMMPS info report",
    "timer": "pdjax reports its own timings",
    "write_data": "pdjax writes no LAMMPS data file",
    "write_restart": "pdjax writes no LAMMPS restart file",
    "restart": "pdjax writes no LAMMPS restart files",
    "write_dump": "pdjax writes no one-off dump (its dump comes from the dump command)",
    "write_coeff": "pdjax writes no coefficient file",
    "processors": "pdjax has no MPI processor grid (its device split is --devices)",
    "package": "pdjax has no accelerator packages (its engine is JAX)",
    "suffix": "pdjax has no accelerated style variants (its engine is JAX)",
    "newton": "pdjax computes every bond from both ends; Newton's third law settings change no result",
    "comm_modify": "pdjax has no MPI ghost-atom communication",
    "comm_style": "pdjax has no MPI ghost-atom communication",
    "balance": "pdjax has no MPI load balancing",
    "shell": "pdjax runs no shell commands",
    "thermo_modify": "pdjax writes its own observables to the H5 file, not LAMMPS's thermo output",
    "thermo_style": "pdjax writes its own observables (kinetic and bond energy, indenter force, damage ...) to "
                    "the H5 file, not LAMMPS's thermo columns",
}
_DUMP_MODIFY_IGNORED = {  # keyword -> number of values; what they change is the file's layout or buffering only
    "append": 1, "buffer": 1, "delay": 1, "fileper": 1, "flush": 1, "header": 1, "label": 1, "maxfiles": 1,
    "nfile": 1, "pad": 1, "pbc": 1, "precision": 1, "scale": 1, "time": 1, "units": 1, "unwrap": 1,
    "image": 1, "types": 1,
}
_FORMAT = re.compile(r"%[-+ 0#]*\d*(?:\.\d+)?(?:l|ll)?[dieEfFgG]")


class _Reader:
    """Executes the commands of a script in order, filling a LammpsDeck."""

    def __init__(self, source: str, folder: Path | None = None, key: str | None = None):
        self.deck = LammpsDeck(source=source)
        self.cmd: Command | None = None
        self.folder = folder  # include FILE is read relative to the script's folder (else the working folder)
        self.key = key or source  # the script's resolved path: an include of it is a cycle
        self.file = ""  # the included file being read, as named ("" for the script)
        self.stack: list[str] = []  # files being read, outermost first (resolved paths)
        self.names: list[str] = []  # the same files as the script names them
        self.step = 0  # LAMMPS's timestep number: the run commands read so far advance it
        self.order = 0
        self.since_next = 0  # commands executed since the last next: a loop without one never ends
        self.jump: tuple[str | None, Command] | None = None  # a jump SELF [label] to do after this command
        self.skip_jump = False  # a next found an exhausted variable: LAMMPS skips the next jump
        self.noticed: set[tuple[str, int, str]] = set()
        self.handlers: dict[str, Callable[[Command], None]] = {
            name[3:]: getattr(self, name) for name in dir(self) if name.startswith("_c_")
        }
        for name in _IGNORED:
            self.handlers.setdefault(name, self._ignored)

    # errors and argument helpers ---------------------------------------------------------------------
    def error(self, message: str, cmd: Command | None = None) -> LammpsInputError:
        cmd = cmd or self.cmd
        if cmd is None:
            return LammpsInputError(f"{self.deck.source}: {message}")
        where = f"{cmd.file} line {cmd.line}" if cmd.file else f"{self.deck.source} line {cmd.line}"
        return LammpsInputError(f"{where} ({cmd.brief()}): {message}", line=cmd.line, command=cmd.name)

    def notice(self, cmd: Command, why: str) -> None:
        """One notice per script line (a loop repeats none): what was read and not acted on, and why."""
        key = (cmd.file, cmd.line, why)
        if key not in self.noticed:
            self.noticed.add(key)
            self.deck.notices.append(f"{cmd.where()} ({cmd.brief()}): {why}")

    def nargs(self, cmd: Command, lo: int, hi: int | None = None, usage: str = "") -> None:
        n = len(cmd.args)
        if n < lo or (hi is not None and n > hi):
            want = f"{lo}" if hi == lo else f"{lo} to {hi}" if hi is not None else f"at least {lo}"
            noun = "argument" if want == "1" else "arguments"
            raise self.error(f"{cmd.name} takes {want} {noun}, got {n}" + (f"; usage: {usage}" if usage else ""))

    def num(self, word: str, what: str) -> float:
        if not _NUMBER.fullmatch(word):
            raise self.error(f"{what} must be a number, got {word!r}")
        v = float(word)
        if not math.isfinite(v):  # 1e999: beyond double precision, read as inf
            raise self.error(f"{what} must be a finite number, got {word!r}, beyond double precision (about "
                             "1.8e308)")
        return v

    def int_(self, word: str, what: str, lo: int | None = None) -> int:
        if not _INT.fullmatch(word):
            raise self.error(f"{what} must be an integer, got {word!r}")
        v = int(word)
        if lo is not None and v < lo:
            raise self.error(f"{what} must be >= {lo}, got {v}")
        return v

    def choice(self, word: str, what: str, options: Sequence[str], unsupported: str = "") -> str:
        if word not in options:
            raise self.error(f"{what} {word!r} is not supported{unsupported}; supported: {', '.join(options)}")
        return word

    def value(self, word: str, what: str) -> Value:
        if word.startswith("v_"):
            return word
        return self.num(word, what)

    def need_box(self, what: str | None = None) -> None:
        if self.deck.box is None:
            raise self.error(f"{what or self.cmd.name} before the simulation box is defined (create_box)")

    def need_no_box(self) -> None:
        if self.deck.box is not None:
            raise self.error(f"{self.cmd.name} after the simulation box is defined (LAMMPS does not allow it)")

    def scale(self, units: str) -> float:
        if units == "box":
            return 1.0
        if self.deck.lattice is None:
            raise self.error("units lattice (the default) needs a lattice command first; add 'units box' or a lattice")
        return self.deck.lattice.spacing

    def keywords(self, words: Sequence[str], allowed: dict[str, Sequence[str] | None], cmd_name: str) -> dict[str, str]:
        """Trailing ``keyword value`` pairs; ``allowed`` maps a keyword to its allowed values (None: any)."""
        out: dict[str, str] = {}
        i = 0
        while i < len(words):
            k = words[i]
            if k not in allowed:
                raise self.error(f"{cmd_name} keyword {k!r} is not supported; supported keywords: "
                                 f"{', '.join(allowed) or 'none'}")
            if i + 1 >= len(words):
                raise self.error(f"{cmd_name} keyword {k!r} needs a value")
            v = words[i + 1]
            if allowed[k] is not None and v not in allowed[k]:
                raise self.error(f"{cmd_name} {k} {v!r} is not supported; supported: {', '.join(allowed[k])}")
            out[k] = v
            i += 2
        return out

    def ctx(self) -> EvalContext:
        return self.deck.context(self.step)

    def group_exists(self, gid: str) -> None:
        if gid != "all" and not any(g.id == gid for g in self.deck.groups):
            raise self.error(f"group {gid!r} is not defined (groups: {', '.join(self._group_ids())})")

    def _group_ids(self) -> list[str]:
        ids = ["all"]
        for g in self.deck.groups:
            if g.id not in ids:
                ids.append(g.id)
        return ids

    def region(self, rid: str) -> RegionDef:
        if rid not in self.deck.regions:
            raise self.error(f"region {rid!r} is not defined (regions: {', '.join(self.deck.regions) or 'none'})")
        return self.deck.regions[rid]

    # the script ----------------------------------------------------------------------------------------
    def read(self, text: str) -> LammpsDeck:
        self._read_file(text, "", self.key)
        self.cmd = None
        return self.deck

    def _read_file(self, text: str, name: str, key: str) -> None:
        """Execute one file's commands; ``jump SELF label`` moves within it (LAMMPS re-reads the file from
        its start to the first ``label`` of that ID)."""
        if key in self.stack:
            chain = " -> ".join([self.deck.source, *self.names[1:], name])
            raise self.error(f"include {name}: that file is already being read ({chain}): an include cycle")
        if len(self.stack) >= _MAX_INCLUDE_DEPTH:
            raise self.error(f"include {name}: more than {_MAX_INCLUDE_DEPTH} nested include files")
        entries = list(logical_lines(text))
        labels: dict[str, int] = {}
        for k, (_, raw) in enumerate(entries):
            w = strip_comment(raw).split()
            if len(w) >= 2 and w[0] == "label":
                labels.setdefault(w[1], k)
        outer = self.file
        self.stack.append(key)
        self.names.append(name)
        self.file = name
        try:
            pc = 0
            while pc < len(entries):
                line, raw = entries[pc]
                pc += 1
                self._execute(line, raw)
                if self.jump is not None:
                    label, cmd = self.jump
                    self.jump = None
                    if label is None:
                        pc = 0
                    elif label not in labels:
                        raise self.error(f"jump: there is no 'label {label}' in {name or self.deck.source}", cmd)
                    else:
                        pc = labels[label] + 1
        finally:
            self.file = outer
            self.stack.pop()
            self.names.pop()

    def _execute(self, line: int, raw: str) -> None:
        """Comment removal, substitution, word splitting and the command's handler, for one command line."""
        body = strip_comment(raw)
        if not body.strip():
            return
        source = " ".join(body.split())
        self.cmd = Command(line, body.split()[0], (), source, self.file, self.order)
        try:
            words = split_words(substitute(body, self.deck.variables, self.ctx()))
        except FormulaError as e:
            raise self.error(str(e)) from None
        if not words:
            return
        self.order += 1
        self.since_next += 1
        self._check_loop_budget()
        cmd = Command(line, words[0], tuple(words[1:]), source, self.file, self.order)
        self.cmd = cmd
        handler = self.handlers.get(cmd.name)
        if handler is None:
            raise self.error(f"unknown or unsupported LAMMPS command {cmd.name!r}; pdjax reads only these "
                             f"commands: {', '.join(SUPPORTED_COMMANDS)}")
        self.deck.commands.append(cmd)
        try:
            handler(cmd)
        except FormulaError as e:
            raise self.error(str(e)) from None
        self.cmd = cmd

    def _check_loop_budget(self) -> None:
        """Stop a loop that never ends, and one too long to read (`_MAX_COMMANDS`), saying which and why."""
        if self.since_next > _MAX_WITHOUT_NEXT:
            raise self.error(f"{_MAX_WITHOUT_NEXT} commands executed with no next among them: an endless label/jump "
                             "loop (a loop ends when next finds its variable exhausted and the jump after it is "
                             "skipped)")
        if self.order > _MAX_COMMANDS:
            raise self.error(f"more than {_MAX_COMMANDS} commands executed: pdjax executes a loop pass by pass as "
                             "LAMMPS does and keeps every command executed, so it stops there (reading more would "
                             "take many minutes and gigabytes); make the loop's passes fewer and longer (run 2500 "
                             "done 1000 times instead of run 25 done 100000 times: the same steps, with fewer "
                             "LAMMPS set-ups, run.setup_at)")

    # commands that change neither the physics nor pdjax's output ------------------------------------
    def _ignored(self, cmd: Command) -> None:
        self.notice(cmd, f"{cmd.name} ignored: {_IGNORED[cmd.name]}")

    def _c_clear(self, cmd: Command) -> None:
        raise self.error("clear starts a new simulation in the same script; pdjax runs one simulation per script: "
                         "split the script at the clear into two scripts")

    def _c_run_style(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 1, "run_style verlet")
        self.choice(cmd.args[0], "run_style", ("verlet",), " (pdjax steps with velocity Verlet)")

    def _c_include(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 1, "include FILE")
        word = cmd.args[0]
        p = Path(word)
        candidates = [p] if p.is_absolute() else [*([self.folder / p] if self.folder else []), Path.cwd() / p]
        found = next((c for c in candidates if c.is_file()), None) or next((c for c in candidates if c.exists()), None)
        if found is None:
            where = " or ".join(str(c) for c in candidates)
            raise self.error(f"include {word}: no such file (looked for {where}; pdjax reads include files "
                             "relative to the script's folder, then the working folder)")
        try:
            text = read_script(found, word) if found.is_file() else read_special(found, word)  # /dev/null: empty
        except LammpsInputError as e:
            raise self.error(f"include {word}: {e}") from None
        self._read_file(text, word, str(found.resolve()))

    def _c_label(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 1, "label ID")

    def _c_jump(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 2, "jump SELF [label]")
        target = cmd.args[0]
        if target != "SELF":
            p = Path(target)
            here = self.stack[-1]
            for c in ([p] if p.is_absolute() else [*([self.folder / p] if self.folder else []), Path.cwd() / p]):
                if c.is_file() and str(c.resolve()) == here:
                    target = "SELF"
            if target != "SELF":
                raise self.error(f"jump to another file ({target}) is not supported; pdjax jumps within the file "
                                 "being read (jump SELF label); use include to read another file")
        if self.skip_jump:  # the loop's variable is exhausted: this jump is skipped and the script goes on
            self.skip_jump = False
            return
        self.jump = (cmd.args[1] if len(cmd.args) > 1 else None, cmd)

    def _c_next(self, cmd: Command) -> None:
        self.nargs(cmd, 1, usage="next VARIABLE [VARIABLE ...]")
        self.since_next = 0  # a loop through next moves on: it ends once its variables are exhausted
        exhausted = [not self.deck.variables.next(name) for name in cmd.args]
        if any(exhausted):
            for name in cmd.args:
                self.deck.variables.delete(name)
            self.skip_jump = True

    def _c_if(self, cmd: Command) -> None:
        usage = 'if "condition" then "command" ... [elif "condition" "command" ...] [else "command" ...]'
        self.nargs(cmd, 3, usage=usage)
        a = cmd.args
        if a[1] != "then":
            raise self.error(f"if: expected 'then' after the condition; usage: {usage}")
        branches: list[tuple[str | None, list[str]]] = [(a[0], [])]
        i = 2
        while i < len(a):
            if a[i] == "elif":
                if i + 1 >= len(a):
                    raise self.error(f"if: elif needs a condition; usage: {usage}")
                branches.append((a[i + 1], []))
                i += 2
            elif a[i] == "else":
                branches.append((None, []))
                i += 1
            else:
                branches[-1][1].append(a[i])
                i += 1
        for cond, commands in branches:
            if cond is not None:
                text = substitute(cond, self.deck.variables, self.ctx())  # quotes kept it from the line's pass
                if self.deck.variables.formula(text, self.ctx()) == 0.0:
                    continue
            for c in commands:
                self._execute(cmd.line, c)
                if self.jump is not None:  # a jump leaves the rest of the if behind
                    return
            return

    def _c_print(self, cmd: Command) -> None:
        self.nargs(cmd, 1, usage='print "text" [file F] [append F] [screen yes|no] [universe yes|no]')
        kw = self.keywords(cmd.args[1:], {"file": None, "append": None, "screen": ("yes", "no"),
                                          "universe": ("yes", "no")}, "print")
        text = substitute(cmd.args[0], self.deck.variables, self.ctx())  # LAMMPS substitutes inside the quotes
        for k in ("file", "append"):
            if k in kw:
                self.notice(cmd, f"print {k} {kw[k]} ignored: pdjax prints the text and writes no file")
        if kw.get("screen", "yes") == "yes":
            self.deck.printed.append((len(self.deck.runs), text))
        if self.deck.runs:
            last = self.deck.runs[-1].cmd
            self.notice(cmd, f"printed when the script is read, before the run (LAMMPS prints it after the run at "
                             f"{last.where()}); its variables have the values they have there")

    def _c_dump_modify(self, cmd: Command) -> None:
        self.nargs(cmd, 2, usage="dump_modify ID keyword value ...")
        did = cmd.args[0]
        if did not in self.deck.dumps:
            raise self.error(f"dump ID {did!r} is not defined (dumps: {', '.join(self.deck.dumps) or 'none'})")
        dp = self.deck.dumps[did]
        a = cmd.args[1:]
        new: dict[str, Any] = {}
        ignored: list[str] = []
        i = 0

        def value(k: str) -> str:
            if i + 1 >= len(a):
                raise self.error(f"dump_modify {k} needs a value")
            return a[i + 1]

        while i < len(a):
            k = a[i]
            if k == "format":
                i = self._dump_format(a, i, did, dp, new)
            elif k == "sort":
                v = value(k)
                if v not in ("id", "off"):
                    raise self.error(f"dump_modify sort {v!r} is not supported; supported: id, off (pdjax writes the "
                                     "atoms in id order)")
                new["sort"] = v
                if v == "off":
                    self.notice(cmd, "dump_modify sort off: pdjax writes the atoms in id order anyway")
                i += 2
            elif k == "every":
                new["every"] = self.int_(value(k), "dump_modify every N", 1)
                i += 2
            elif k == "first":
                self.choice(value(k), "dump_modify first", ("no",), " (a frame at the first step of every run)")
                i += 2
            elif k in ("thresh", "region", "refresh"):
                raise self.error(f"dump_modify {k} is not supported: it selects which atoms a frame holds, and "
                                 "pdjax's dump writes every node")
            elif k == "colname":
                n = 1 if value(k) == "default" else 2
                ignored.append(k)
                i += 1 + n
            elif k == "element":
                ignored.append(k)
                i += 1 + (self.deck.box.ntypes if self.deck.box else 1)
            elif k in _DUMP_MODIFY_IGNORED:
                value(k)
                ignored.append(k)
                i += 1 + _DUMP_MODIFY_IGNORED[k]
            else:
                raise self.error(f"dump_modify keyword {k!r} is not supported; supported: format, sort, every, first "
                                 f"no, and (ignored) {', '.join(sorted([*_DUMP_MODIFY_IGNORED, 'colname', 'element']))}")
        if ignored:
            self.notice(cmd, f"dump_modify {', '.join(ignored)} ignored: pdjax writes the dump's layout its own way")
        self.deck.dumps[did] = replace(dp, **new)

    def _dump_format(self, a: list[str], i: int, did: str, dp, new: dict[str, Any]) -> int:
        """``dump_modify ... format SUB F`` at a[i] into ``new``; the index after it."""
        ncol = len(dp.columns)
        if i + 1 >= len(a):
            raise self.error("dump_modify format needs a value")
        sub = a[i + 1]
        if sub == "none":
            new.update(format_line=None, format_int=None, format_float=None, format_columns=())
            return i + 2
        if i + 2 >= len(a):
            raise self.error(f"dump_modify format {sub} needs a format")
        f = a[i + 2]

        def fmt(word: str, what: str) -> str:
            if not _FORMAT.fullmatch(word):
                raise self.error(f"dump_modify format {what} {word!r}: pdjax writes one C format per column, "
                                 "%d or %i for integers and %g, %e or %f (with width and precision) for numbers")
            return word

        if sub == "line":
            words = f.split()
            if len(words) != ncol:
                raise self.error(f"dump_modify format line has {len(words)} formats for the {ncol} columns of "
                                 f"dump {did} ({' '.join(dp.columns)})")
            new["format_line"] = tuple(fmt(w, "line") for w in words)
        elif sub in ("int", "float"):
            new[f"format_{sub}"] = fmt(f, sub)
        elif sub.isdigit() and 1 <= int(sub) <= ncol:
            cols = dict(new.get("format_columns", dp.format_columns))
            cols[int(sub)] = fmt(f, sub)
            new["format_columns"] = tuple(sorted(cols.items()))
        else:
            raise self.error(f"dump_modify format {sub!r}: expected line, int, float, none or a column number "
                             f"1 to {ncol}")
        return i + 3

    def _c_undump(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 1, "undump ID")
        if cmd.args[0] not in self.deck.dumps:
            raise self.error(f"dump ID {cmd.args[0]!r} is not defined (dumps: {', '.join(self.deck.dumps) or 'none'})")
        del self.deck.dumps[cmd.args[0]]

    def _c_unfix(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 1, "unfix ID")
        if cmd.args[0] not in self.deck.fixes:
            raise self.error(f"fix ID {cmd.args[0]!r} is not defined (fixes: {', '.join(self.deck.fixes) or 'none'})")
        del self.deck.fixes[cmd.args[0]]

    def _c_displace_atoms(self, cmd: Command) -> None:
        usage = "displace_atoms GROUP move dx dy dz [units box|lattice]"
        self.nargs(cmd, 2, usage=usage)
        self.need_box()
        gid, style = cmd.args[0], cmd.args[1]
        self.group_exists(gid)
        self.choice(style, "displace_atoms style", ("move",), " (pdjax translates the atoms rigidly)")
        self.nargs(cmd, 5, usage=usage)
        kw = self.keywords(cmd.args[5:], {"units": ("box", "lattice")}, "displace_atoms")
        s = self.scale(kw.get("units", "lattice"))
        delta = []
        for w, d in zip(cmd.args[2:5], "xyz"):
            if w.startswith("v_"):
                raise self.error(f"displace_atoms move d{d} = {w}: variable displacements are not supported")
            delta.append(self.num(w, f"d{d}") * s)
        self.deck.displaces.append(DisplaceCommand(gid, tuple(delta), cmd))

    # commands (one method each, _c_<name>) ----------------------------------------------------------------
    def _c_units(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 1)
        self.need_no_box()
        if cmd.args[0] != "si":
            raise self.error(f"units {cmd.args[0]} is not supported; pdjax reads SI scripts only (units si)")
        self.deck.units = "si"

    def _c_dimension(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 1)
        self.need_no_box()
        if cmd.args[0] != "3":
            raise self.error(f"dimension {cmd.args[0]} is not supported; pdjax is 3d only (dimension 3)")

    def _c_boundary(self, cmd: Command) -> None:
        self.nargs(cmd, 3, 3, "boundary x y z with s, f or m per dimension")
        self.need_no_box()
        out = []
        for d, w in zip("xyz", cmd.args):
            if "p" in w:
                raise self.error(f"periodic boundaries are not supported (boundary {d} = {w!r}); use s, f or m")
            if not re.fullmatch(r"[sfm]{1,2}", w):
                raise self.error(f"boundary {d} = {w!r}: expected s, f or m (or two of them, lo and hi)")
            out.append(w * 2 if len(w) == 1 else w)
        self.deck.boundary = tuple(out)  # type: ignore[assignment]

    def _c_atom_style(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 1)
        self.need_no_box()
        if cmd.args[0] != "peri":
            raise self.error(f"atom_style {cmd.args[0]} is not supported; pdjax reads atom_style peri")
        self.deck.atom_style = "peri"

    def _c_atom_modify(self, cmd: Command) -> None:
        # map and sort only change LAMMPS's bookkeeping (atom-id lookup, memory order): accepted, recorded
        i, a = 0, cmd.args
        if not a:
            raise self.error("atom_modify needs a keyword (map or sort)")
        while i < len(a):
            if a[i] == "map" and i + 1 < len(a):
                self.choice(a[i + 1], "atom_modify map", ("array", "hash", "yes"))
                i += 2
            elif a[i] == "sort" and i + 2 < len(a):
                self.int_(a[i + 1], "atom_modify sort Nfreq", 0)
                self.num(a[i + 2], "atom_modify sort binsize")
                i += 3
            else:
                raise self.error(f"atom_modify {a[i]!r} is not supported; supported: map array|hash|yes, sort Nfreq binsize")
        self.deck.atom_modify.append(cmd)

    def _c_neighbor(self, cmd: Command) -> None:
        self.nargs(cmd, 2, 2, "neighbor SKIN bin")
        skin = self.num(cmd.args[0], "neighbor skin")
        self.choice(cmd.args[1], "neighbor style", ("bin", "nsq", "multi"))
        self.deck.neighbor = (skin, cmd.args[1])  # recorded: pdjax builds its own bond family and contact list

    def _c_neigh_modify(self, cmd: Command) -> None:
        self.nargs(cmd, 1)
        self.deck.neigh_modify.append(cmd.args)  # recorded: pdjax rebuilds its contact list by its own skin test

    def _c_lattice(self, cmd: Command) -> None:
        self.nargs(cmd, 2, 2, "lattice sc A (no further keywords)")
        self.choice(cmd.args[0], "lattice style", ("sc",))
        a = self.num(cmd.args[1], "lattice constant")
        if a <= 0.0:
            raise self.error(f"lattice constant must be > 0, got {a}")
        self.deck.lattice = LatticeDef("sc", a, a, cmd)  # units si: the scale is the lattice constant

    def _c_region(self, cmd: Command) -> None:
        self.nargs(cmd, 2)
        rid, style = cmd.args[0], cmd.args[1]
        if rid in self.deck.regions:
            raise self.error(f"region ID {rid!r} is already used (line {self.deck.regions[rid].cmd.line})")
        if not _NAME.fullmatch(rid):
            raise self.error(f"region ID {rid!r}: use letters, digits and underscores")
        self.choice(style, "region style", SUPPORTED_REGION_STYLES)
        npar = {"block": 6, "sphere": 4, "cylinder": 6}[style]
        par = list(cmd.args[2: 2 + npar])
        if len(par) < npar:
            usage = {"block": "region ID block xlo xhi ylo yhi zlo zhi",
                     "sphere": "region ID sphere x y z radius",
                     "cylinder": "region ID cylinder dim c1 c2 radius lo hi"}[style]
            raise self.error(f"region {style} needs {npar} values; usage: {usage} [side in|out] [units box|lattice]")
        kw = self.keywords(cmd.args[2 + npar:], {"side": ("in", "out"), "units": ("box", "lattice")}, "region")
        units = kw.get("units", "lattice")
        s = self.scale(units)
        box = self.deck.box

        def coord(word: str, d: int, what: str, lo_end: bool, edge_ok: bool = True) -> float:
            if word in ("INF", "EDGE") and edge_ok:
                if box is None:
                    raise self.error(f"{what} = {word} needs the simulation box (LAMMPS: cannot use region INF "
                                     "or EDGE when box does not exist)")
                if word == "INF":
                    return -math.inf if lo_end else math.inf
                return box.bounds[d][0 if lo_end else 1]  # EDGE: the box face, in box units (not scaled)
            if word.startswith("v_"):
                raise self.error(f"{what} = {word}: regions defined by variables are not supported")
            return self.num(word, what) * s

        if style == "block":
            bounds = tuple(coord(w, k // 2, f"{'xyz'[k // 2]}{'lo' if k % 2 == 0 else 'hi'}", k % 2 == 0)
                           for k, w in enumerate(par))
            for d in range(3):
                if bounds[2 * d + 1] < bounds[2 * d]:
                    raise self.error(f"region block: {'xyz'[d]}hi < {'xyz'[d]}lo")
            params: dict[str, Any] = {"bounds": bounds}
        elif style == "sphere":
            center = tuple(coord(w, d, "xyz"[d], True, edge_ok=False) for d, w in enumerate(par[:3]))
            params = {"center": center, "radius": coord(par[3], 0, "radius", True, edge_ok=False)}
            if params["radius"] < 0:
                raise self.error("region sphere radius must be >= 0")
        else:
            axis = self.choice(par[0], "cylinder dim", ("x", "y", "z"))
            ax = AXES[axis]
            across = [d for d in range(3) if d != ax]
            center = tuple(coord(par[1 + k], across[k], f"c{k + 1}", True, edge_ok=False) for k in range(2))
            radius = coord(par[3], across[0], "radius", True, edge_ok=False)
            lo = coord(par[4], ax, "lo", True)
            hi = coord(par[5], ax, "hi", False)
            if radius < 0 or hi < lo:
                raise self.error("region cylinder needs radius >= 0 and lo <= hi")
            params = {"axis": axis, "center": center, "radius": radius, "lo": lo, "hi": hi}
        self.deck.regions[rid] = RegionDef(rid, style, kw.get("side", "in"), units, params, cmd)

    def _c_create_box(self, cmd: Command) -> None:
        self.nargs(cmd, 2, 2, "create_box N region-ID (no keywords)")
        if self.deck.box is not None:
            raise self.error(f"the simulation box already exists (line {self.deck.box.cmd.line})")
        if self.deck.atom_style is None:
            raise self.error("create_box before atom_style peri (LAMMPS would use atom_style atomic)")
        n = self.int_(cmd.args[0], "number of atom types", 1)
        reg = self.region(cmd.args[1])
        if reg.side != "in":
            raise self.error(f"create_box region {reg.id!r} has side out: it has no finite extent")
        bbox = reg.to_region().bounding_box()
        if not np.all(np.isfinite(bbox)):
            raise self.error(f"create_box region {reg.id!r} must have a finite extent")
        bounds = []
        for d in range(3):
            lo, hi = float(bbox[d, 0]), float(bbox[d, 1])
            length = hi - lo
            lo_style, hi_style = self.deck.boundary[d]
            if lo_style == "p" or hi_style == "p":
                raise self.error("periodic boundaries are not supported (LAMMPS's default boundary is p p p: "
                                 "add 'boundary s s s' before create_box)")
            bounds.append((lo - _SHRINK_SMALL * length if lo_style == "s" else lo,
                           hi + _SHRINK_SMALL * length if hi_style == "s" else hi))
        self.deck.box = BoxDef(n, reg.id, tuple(bounds), cmd)

    def _c_create_atoms(self, cmd: Command) -> None:
        self.nargs(cmd, 2)
        self.need_box()
        t = self.int_(cmd.args[0], "atom type", 1)
        if t > self.deck.box.ntypes:
            raise self.error(f"atom type {t} > the {self.deck.box.ntypes} types of create_box")
        if self.deck.lattice is None:
            raise self.error("create_atoms needs a lattice command first")
        if cmd.args[1] == "region":
            self.nargs(cmd, 3, 3, "create_atoms TYPE region ID (no keywords)")
            self.region(cmd.args[2])
            self.deck.creates.append(CreateAtoms(t, cmd.args[2], cmd))
        elif cmd.args[1] == "box":
            self.nargs(cmd, 2, 2, "create_atoms TYPE box (no keywords)")
            self.deck.creates.append(CreateAtoms(t, None, cmd))
        else:
            raise self.error(f"create_atoms style {cmd.args[1]!r} is not supported; supported: region ID, box")

    def _c_pair_style(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 1)
        if cmd.args[0] != "peri/pmb":
            raise self.error(f"pair_style {cmd.args[0]} is not supported; pdjax implements pair_style peri/pmb")
        self.deck.pair_style = cmd

    def _type_range(self, word: str, n: int) -> range:
        m = re.fullmatch(r"(\d*)\*(\d*)", word)
        if m:
            lo = int(m.group(1)) if m.group(1) else 1
            hi = int(m.group(2)) if m.group(2) else n
        elif word.isdigit():
            lo = hi = int(word)
        else:
            raise self.error(f"atom type {word!r}: expected N, *, *N, N* or M*N")
        if lo < 1 or hi > n or lo > hi:
            raise self.error(f"atom types {word!r} are outside 1..{n} (create_box {n})")
        return range(lo, hi + 1)

    def _c_pair_coeff(self, cmd: Command) -> None:
        self.nargs(cmd, 6, 6, "pair_coeff I J c horizon s00 alpha")
        self.need_box()
        if self.deck.pair_style is None:
            raise self.error("pair_coeff before pair_style")
        n = self.deck.box.ntypes
        ri, rj = self._type_range(cmd.args[0], n), self._type_range(cmd.args[1], n)
        if cmd.args[0].isdigit() and cmd.args[1].isdigit() and ri.start > rj.start:
            ri, rj = rj, ri  # LAMMPS swaps I > J
        c, horizon, s00, alpha = (self.num(w, k) for w, k in zip(cmd.args[2:], ("c", "horizon", "s00", "alpha")))
        count = 0
        for i in ri:
            for j in rj:
                if j >= i:
                    self.deck.pair_coeffs[(i, j)] = PairCoeff(c, horizon, s00, alpha, cmd)
                    count += 1
        if count == 0:
            raise self.error("pair_coeff sets no type pair (I must not exceed J)")

    def _c_set(self, cmd: Command) -> None:
        self.nargs(cmd, 4, usage="set group|region|type ID density|volume|type VALUE ...")
        self.need_box()
        sel, sid = cmd.args[0], cmd.args[1]
        self.choice(sel, "set style", ("group", "region", "type"))
        if sel == "group":
            self.group_exists(sid)
        elif sel == "region":
            self.region(sid)
        else:
            self._type_range(sid, self.deck.box.ntypes)
        rest = cmd.args[2:]
        if len(rest) % 2:
            raise self.error("set needs keyword value pairs")
        for k, v in zip(rest[::2], rest[1::2]):
            self.choice(k, "set keyword", ("density", "volume", "type"))
            if k == "type":
                t = self.int_(v, "set type", 1)
                if t > self.deck.box.ntypes:
                    raise self.error(f"set type {t} > the {self.deck.box.ntypes} types of create_box")
                value = float(t)
            else:
                value = self.num(v, f"set {k}")
                if value <= 0:
                    raise self.error(f"set {k} must be > 0, got {value}")
            self.deck.sets.append(SetCommand(sel, sid, k, value, cmd))

    def _c_group(self, cmd: Command) -> None:
        self.nargs(cmd, 2)
        self.need_box()
        gid = cmd.args[0]
        if gid == "all":
            raise self.error("group 'all' is predefined; pdjax does not change it")
        if not _NAME.fullmatch(gid):
            raise self.error(f"group ID {gid!r}: use letters, digits and underscores")
        if cmd.args[1] != "region":
            raise self.error(f"group style {cmd.args[1]!r} is not supported; supported: group ID region REGION-ID")
        self.nargs(cmd, 3, 3, "group ID region REGION-ID")
        self.region(cmd.args[2])
        self.deck.groups.append(GroupDef(gid, cmd.args[2], cmd))

    def _c_velocity(self, cmd: Command) -> None:
        self.nargs(cmd, 2)
        self.need_box()
        gid, style = cmd.args[0], cmd.args[1]
        self.group_exists(gid)
        self.choice(style, "velocity style", ("set", "ramp"))
        allowed = {"sum": ("no", "yes"), "units": ("box", "lattice")}
        if style == "set":
            self.nargs(cmd, 5, usage="velocity GROUP set vx vy vz [sum no|yes] [units box|lattice]")
            kw = self.keywords(cmd.args[5:], allowed, "velocity")
            s = self.scale(kw.get("units", "lattice"))
            vals = []
            for w, d in zip(cmd.args[2:5], "xyz"):
                if w == "NULL":
                    vals.append(None)
                elif w.startswith("v_"):
                    raise self.error(f"velocity set v{d} = {w}: variable velocities are not supported")
                else:
                    vals.append(self.num(w, f"v{d}") * s)
            self.deck.velocities.append(VelocityCommand(gid, "set", tuple(vals), None, kw.get("sum") == "yes", cmd))
        else:
            self.nargs(cmd, 8, usage="velocity GROUP ramp vdim vlo vhi dim clo chi [sum no|yes] [units box|lattice]")
            kw = self.keywords(cmd.args[8:], allowed, "velocity")
            s = self.scale(kw.get("units", "lattice"))
            vdim = self.choice(cmd.args[2], "velocity ramp component", ("vx", "vy", "vz"))
            dim = self.choice(cmd.args[5], "velocity ramp coordinate", ("x", "y", "z"))
            vals = tuple(self.num(w, k) * s for w, k in zip(cmd.args[3:5] + cmd.args[6:8], ("vlo", "vhi", "clo", "chi")))
            self.deck.velocities.append(VelocityCommand(gid, "ramp", vals, (vdim, dim), kw.get("sum") == "yes", cmd))

    def _c_fix(self, cmd: Command) -> None:
        self.nargs(cmd, 3, usage="fix ID GROUP style args")
        self.need_box("fix")
        fid, gid, style = cmd.args[:3]
        self.group_exists(gid)
        if style not in SUPPORTED_FIX_STYLES:
            raise self.error(f"fix style {style!r} is not supported; supported fix styles: {', '.join(SUPPORTED_FIX_STYLES)}")
        old = self.deck.fixes.get(fid)
        if old is not None and old.style != style:
            raise self.error(f"fix {fid} replaces a fix {old.style} (line {old.cmd.line}) by a fix {style}: "
                             "LAMMPS requires the same style")
        a = cmd.args[3:]
        if style == "nve":
            if a:
                raise self.error("fix nve takes no arguments")
            fix: FixDef = FixDef(fid, gid, style, cmd)
        elif style == "setforce":
            if len(a) != 3:
                raise self.error(f"fix setforce takes fx fy fz (numbers, NULL or v_name) and no keywords; got {len(a)} arguments")
            vals = tuple(None if w == "NULL" else self.value(w, f"f{d}") for w, d in zip(a, "xyz"))
            fix = SetforceFix(fid, gid, style, cmd, values=vals)
        else:
            fix = self._indent(fid, gid, cmd, a)
        self.deck.fixes[fid] = fix

    def _indent(self, fid: str, gid: str, cmd: Command, a: Sequence[str]) -> IndentFix:
        if not a:
            raise self.error("fix indent needs K and a sphere, cylinder or plane keyword")
        K = self.num(a[0], "fix indent K")
        geom: dict[str, Any] = {}
        side, units = "out", "lattice"
        vel = (0.0, 0.0, 0.0)
        i = 1
        while i < len(a):
            k = a[i]
            if k == "sphere":
                if len(a) < i + 5:
                    raise self.error("fix indent sphere needs x y z R")
                geom = {"geometry": "sphere", "center": [self.value(w, n) for w, n in zip(a[i + 1: i + 4], "xyz")],
                        "radius": self.value(a[i + 4], "R")}
                i += 5
            elif k == "cylinder":
                if len(a) < i + 5:
                    raise self.error("fix indent cylinder needs dim c1 c2 R")
                geom = {"geometry": "cylinder", "axis": self.choice(a[i + 1], "cylinder dim", ("x", "y", "z")),
                        "center": [self.value(w, n) for w, n in zip(a[i + 2: i + 4], ("c1", "c2"))],
                        "radius": self.value(a[i + 4], "R")}
                i += 5
            elif k == "plane":
                if len(a) < i + 4:
                    raise self.error("fix indent plane needs dim pos lo|hi")
                geom = {"geometry": "plane", "axis": self.choice(a[i + 1], "plane dim", ("x", "y", "z")),
                        "center": [self.value(a[i + 2], "pos")],
                        "plane_side": self.choice(a[i + 3], "plane side", ("lo", "hi")), "radius": 0.0}
                i += 4
            elif k == "vel":  # older LAMMPS (e.g. the 2010 PERI examples): the centre moves at this velocity
                if len(a) < i + 4:
                    raise self.error("fix indent vel needs vx vy vz")
                vel = tuple(self.num(w, f"fix indent vel v{n}") for w, n in zip(a[i + 1: i + 4], "xyz"))
                i += 4
            elif k in ("side", "units") and i + 1 < len(a):
                if k == "side":
                    side = self.choice(a[i + 1], "fix indent side", ("in", "out"))
                else:
                    units = self.choice(a[i + 1], "fix indent units", ("box", "lattice"))
                i += 2
            else:
                raise self.error(f"fix indent keyword {k!r} is not supported; supported: sphere, cylinder, plane, "
                                 "side, units, vel")
        if not geom:
            raise self.error("fix indent needs a sphere, cylinder or plane keyword")
        s = self.scale(units)
        # numbers are scaled by the lattice spacing for units lattice; v_name values are not (fix indent manual)
        sc = lambda v: v * s if isinstance(v, float) else v
        geom["center"] = tuple(sc(v) for v in geom["center"])
        geom["radius"] = sc(geom["radius"])
        return IndentFix(fid, gid, "indent", cmd, K=K, side=side, units=units, vel=tuple(v * s for v in vel), **geom)

    def _c_compute(self, cmd: Command) -> None:
        self.nargs(cmd, 3, 3, "compute ID GROUP damage/atom")
        self.need_box()
        cid, gid, style = cmd.args
        self.group_exists(gid)
        if style != "damage/atom":
            raise self.error(f"compute style {style!r} is not supported; supported: damage/atom")
        if cid in self.deck.computes:
            raise self.error(f"compute ID {cid!r} is already used (line {self.deck.computes[cid].cmd.line})")
        self.deck.computes[cid] = ComputeDef(cid, gid, style, cmd)

    def _c_timestep(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 1)
        dt = self.num(cmd.args[0], "timestep")
        if dt <= 0:
            raise self.error(f"timestep must be > 0, got {dt}")
        self.deck.timestep = dt
        self.deck.timestep_cmd = cmd

    def _c_thermo(self, cmd: Command) -> None:
        self.nargs(cmd, 1, 1)
        self.deck.thermo_every = self.int_(cmd.args[0], "thermo N", 0)

    def _c_thermo_style(self, cmd: Command) -> None:
        self.nargs(cmd, 1)
        self.deck.thermo_style = cmd.args  # recorded: pdjax writes its own observables
        self.notice(cmd, f"thermo_style ignored: {_IGNORED['thermo_style']}")

    def _c_dump(self, cmd: Command) -> None:
        self.nargs(cmd, 5, usage="dump ID GROUP custom N FILE columns...")
        self.need_box()
        did, gid, style = cmd.args[:3]
        self.group_exists(gid)
        if style != "custom":
            raise self.error(f"dump style {style!r} is not supported; supported: custom (id type x y z c_ID)")
        if did in self.deck.dumps:
            raise self.error(f"dump ID {did!r} is already used (line {self.deck.dumps[did].cmd.line})")
        every = self.int_(cmd.args[3], "dump N", 1)
        self.deck.dumps[did] = DumpDef(did, gid, style, every, cmd.args[4], tuple(cmd.args[5:]), cmd)

    def _c_run(self, cmd: Command) -> None:
        usage = "run N [upto] [pre yes|no] [post yes|no]"
        self.nargs(cmd, 1, usage=usage)
        self.need_box("run")
        n = self.int_(cmd.args[0], "run N", 0)
        rest = list(cmd.args[1:])
        upto = "upto" in rest
        if upto:
            rest.remove("upto")
        for k in ("start", "stop", "every"):
            if k in rest:
                raise self.error(f"run keyword {k!r} is not supported; supported: upto, pre, post ({usage})")
        self.keywords(rest, {"pre": ("yes", "no"), "post": ("yes", "no")}, "run")
        steps = n - self.step if upto else n
        if steps < 0:
            raise self.error(f"run {n} upto: the run is already at step {self.step}")
        pre = not any(k == "pre" and v == "no" for k, v in zip(rest, rest[1:]))
        self.deck.runs.append(RunCommand(steps, cmd, self.step, pre))
        self.step += steps
        d = self.deck  # what the run ran with: commands after the last run change nothing it ran
        d.at_last_run = {"fixes": dict(d.fixes), "dumps": dict(d.dumps), "computes": dict(d.computes),
                         "pair_coeffs": dict(d.pair_coeffs), "timestep": d.timestep, "thermo_every": d.thermo_every}

    def _c_variable(self, cmd: Command) -> None:
        self.nargs(cmd, 2)
        name, style = cmd.args[0], cmd.args[1]
        if not _NAME.fullmatch(name):
            raise self.error(f"variable name {name!r}: use letters, digits and underscores")
        self.choice(style, "variable style", SUPPORTED_VARIABLE_STYLES)
        rest = cmd.args[2:]
        v = self.deck.variables
        if style == "delete":
            if rest:
                raise self.error("variable NAME delete takes no further arguments")
            v.delete(name)
            return
        if not rest:
            raise self.error(f"variable {style} needs a value")
        o = cmd.order
        if style == "equal":  # LAMMPS joins several words of an equal-style formula with spaces
            v.define(name, "equal", " ".join(rest), cmd.line, order=o)
        elif style == "string":
            if len(rest) != 1:
                raise self.error("variable string takes one word; quote a text with spaces")
            v.define(name, "string", substitute(rest[0], v, self.ctx()), cmd.line, order=o)  # substituted now
        elif style == "index":
            v.define(name, "index", rest[0], cmd.line, rest[1:], order=o)  # next moves along the values
        else:
            usage = "variable NAME loop N [pad] or loop N1 N2 [pad]"
            words = list(rest)
            pad = words[-1] == "pad"
            if pad:
                words.pop()
            if len(words) not in (1, 2):
                raise self.error(f"variable loop takes one or two integers; usage: {usage}")
            lo, hi = (1, self.int_(words[0], "loop N", 1)) if len(words) == 1 else \
                (self.int_(words[0], "loop N1", 0), self.int_(words[1], "loop N2", 0))
            if hi < lo:
                raise self.error(f"variable loop {lo} {hi}: N2 must be >= N1")
            values = LoopValues(lo, hi, len(str(hi)) if pad else 0)  # made one by one as next asks
            v.define(name, "loop", values[0], cmd.line, values[1:], order=o)


#: Commands pdjax reads: those it acts on and those it accepts with a notice (IGNORED_COMMANDS); ``clear`` is refused.
SUPPORTED_COMMANDS: tuple[str, ...] = tuple(sorted({n[3:] for n in dir(_Reader) if n.startswith("_c_")} - {"clear"}
                                                   | set(_IGNORED)))
#: Commands accepted with one notice each, since pdjax has no such output or setting (the notice says why).
IGNORED_COMMANDS: tuple[str, ...] = tuple(sorted(_IGNORED))


def parse_lammps_text(text: str, source: str = "<script>", folder: str | Path | None = None) -> LammpsDeck:
    """Read a LAMMPS input script given as text; ``source`` names it in error messages; ``include FILE``
    reads FILE relative to ``folder`` (default: the working folder)."""
    return _Reader(source, Path(folder) if folder is not None else None).read(text.removeprefix(BOM))


def parse_lammps_script(path: str | Path) -> LammpsDeck:
    """Read a LAMMPS input script file into a :class:`LammpsDeck` (``include`` files relative to its folder)."""
    p = Path(path)
    if not p.is_file():
        raise LammpsInputError(f"LAMMPS script {str(p)!r} does not exist")
    return _Reader(p.name, p.parent, str(p.resolve())).read(read_script(p))
