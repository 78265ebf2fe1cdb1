"""LAMMPS input scripts (PERI package) as pdjax scenes.

``pdjax run SCRIPT.in`` reads a LAMMPS input script with LAMMPS's meaning, for the subset of commands the
pdjax engine supports, and runs it.  Commands that change no physics and have no pdjax counterpart (log,
info, write_restart, processors ..., :data:`IGNORED_COMMANDS`) are accepted with one notice each
(``deck.notices``: the line, the command and why); every other command, style or keyword stops with a
:class:`LammpsInputError` that names the script line, the command and what is supported: nothing is
skipped silently.  ``include`` files are read (relative to the script's folder), ``label``/``jump
SELF``/``next`` loops and ``if`` are executed, ``print`` texts are kept in ``deck.printed``, and several
``run`` commands become one run when nothing between them changes the physics.

Two stages:

1. :func:`parse_lammps_script` / :func:`parse_lammps_text` read the script into a :class:`LammpsDeck`, a
   typed record of what the script sets up (lattice, regions, box, created atoms, per-type pair
   coefficients, ``set`` commands, groups, velocities, fixes, computes, timestep, thermo, dumps, runs and
   the variables).  The reader follows LAMMPS's input parsing (``Commands_parse`` in the LAMMPS manual):
   a line ending in ``&`` continues on the next one (the ``&`` and the line break are removed, also
   inside a comment); ``#`` starts a comment outside quotes; ``$x``, ``${name}`` and ``$(expr)`` are
   substituted outside quotes, equal-style values formatted as ``%.15g`` and ``$(expr)`` as ``%.20g``
   (or ``$(expr:%fmt)``); words are split on white space, and a quoted word ('...', "..." or \"\"\"...\"\"\")
   is one word.  Commands are executed in order, so a ``${name}`` sees the variables defined above it.
   Equal-style variables are formulas evaluated when referenced (``v_name`` in a formula or a fix
   argument, or ``${name}``), with the step and timestep of that moment.
2. :func:`deck_to_scene_dict` turns the deck into a pdjax scene table (the TOML schema of
   :mod:`pdjax.scene`) for what the engine can do today, replaying the atom set-up (create_atoms, group,
   set, velocity) on the lattice points; whatever it cannot do yet is reported, every such command with
   its line, in one :class:`LammpsInputError`.

:func:`load_lammps_script` does both and validates the result (``pdjax.scene.scene_from_dict``);
:func:`scene_from_deck` does the second for a deck already read (``deck.notes`` then holds the remarks of the
conversion, e.g. a LAMMPS default it used).  LAMMPS behaviour that decides a result (create_box's box, which
lattice points create_atoms makes, group and ``set`` timing, formula rules) was checked by running LAMMPS
22 Jul 2025; ``tests/test_lammps_input.py`` repeats those checks against LAMMPS when it is installed.

Formulas (:func:`evaluate_formula`) follow LAMMPS's rules, checked against LAMMPS 22 Jul 2025:
unary ``-`` and ``!`` bind tightest, then ``^``, then ``* / %``, ``+ -``, ``< <= > >=``, ``== !=``, ``&&``,
``||``; all binary operators, ``^`` included, group left to right (LAMMPS gives ``2^3^2 = 64`` and
``-2^2 = 4``); ``log`` is base 10 and ``ln`` natural; ``round(x) = floor(x + 0.5)``; ``%`` is C's fmod;
there is no unary ``+``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence, Union

import numpy as np

from pdjax.lattice import AXES, Region, fill
from pdjax.scene import Scene, SceneError, apply_overrides, scene_from_dict

__all__ = [
    "LammpsInputError", "LammpsDeck", "EvalContext", "Variables", "SUPPORTED_COMMANDS", "IGNORED_COMMANDS",
    "parse_lammps_script", "parse_lammps_text", "deck_to_scene_dict", "load_lammps_script",
    "is_lammps_script", "evaluate_formula", "scene_from_deck",
]


class LammpsInputError(SceneError):
    """A LAMMPS script uses something pdjax cannot read or cannot run yet.

    ``line`` and ``command`` are those of the (first) offending command, when there is one;
    ``issues`` lists ``(line, command, reason)`` for every command a conversion could not handle.
    """

    def __init__(self, message: str, *, line: int | None = None, command: str | None = None,
                 issues: Sequence[tuple[int | None, str, str]] = ()):
        super().__init__(message)
        self.line = line
        self.command = command
        self.issues = list(issues)


class _FormulaError(Exception):
    """A formula could not be evaluated; the caller adds the line and the command."""


# LAMMPS defaults used here (LAMMPS manual, `units` command: si has a default timestep of 1e-8 s; create_atoms
# of atom_style peri gives density ("mass") 1 and volume 1 until `set` changes them, checked with LAMMPS).
DEFAULT_TIMESTEP_SI = 1.0e-8
DEFAULT_DENSITY = 1.0
DEFAULT_VOLUME = 1.0
_SHRINK_SMALL = 1.0e-4  # create_box expands shrink-wrapped ('s') box faces by 1e-4 of the box length
_TOL = 1e-9  # geometric tolerance in lattice spacings, as pdjax.lattice

SUPPORTED_FIX_STYLES = ("indent", "nve", "setforce")
SUPPORTED_REGION_STYLES = ("block", "cylinder", "sphere")
SUPPORTED_VARIABLE_STYLES = ("delete", "equal", "index", "loop", "string")


# ==================================================================================================
# formulas
# ==================================================================================================

@dataclass(frozen=True)
class EvalContext:
    """What a formula sees besides numbers and variables: the thermo keywords pdjax knows.

    ``step`` and ``dt`` are LAMMPS's current timestep number and timestep size; ``box`` says whether the
    simulation box exists (LAMMPS refuses thermo keywords before it does); ``lattice`` is the lattice
    spacing (xlat = ylat = zlat for ``lattice sc``) or None.
    """

    step: int = 0
    dt: float = DEFAULT_TIMESTEP_SI
    box: bool = True
    lattice: float | None = None


_FORMULA_TOKEN = re.compile(
    r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)"
    r"|(?P<name>[A-Za-z_][A-Za-z0-9_]*(?:\[[^\]]*\])?)"
    r"|(?P<op>==|!=|<=|>=|&&|\|\||[-+*/^%(),<>!]))"
)
_CONSTANTS = {"PI": math.pi, "on": 1.0, "off": 0.0, "true": 1.0, "false": 0.0, "yes": 1.0, "no": 0.0}
_THERMO_KEYWORDS = ("step", "elapsed", "elaplong", "dt", "time", "xlat", "ylat", "zlat")


def _f_sqrt(x: float) -> float:
    if x < 0.0:
        raise _FormulaError("sqrt of a negative value")
    return math.sqrt(x)


def _f_log(base10: bool) -> Callable[[float], float]:
    def f(x: float) -> float:
        if x <= 0.0:
            raise _FormulaError("log of a zero or negative value")
        return math.log10(x) if base10 else math.log(x)
    return f


def _f_exp(x: float) -> float:
    try:
        return math.exp(x)
    except OverflowError:
        return math.inf


def _f_arc(fn: Callable[[float], float], name: str) -> Callable[[float], float]:
    def f(x: float) -> float:
        if not -1.0 <= x <= 1.0:
            raise _FormulaError(f"{name} of a value outside [-1, 1]")
        return fn(x)
    return f


_FUNCTIONS: dict[str, tuple[int, Callable[..., float]]] = {
    "sqrt": (1, _f_sqrt), "exp": (1, _f_exp), "ln": (1, _f_log(False)), "log": (1, _f_log(True)),
    "abs": (1, abs), "sin": (1, math.sin), "cos": (1, math.cos), "tan": (1, math.tan),
    "asin": (1, _f_arc(math.asin, "asin")), "acos": (1, _f_arc(math.acos, "acos")), "atan": (1, math.atan),
    "atan2": (2, math.atan2), "floor": (1, lambda x: float(math.floor(x))),
    "ceil": (1, lambda x: float(math.ceil(x))), "round": (1, lambda x: float(math.floor(x + 0.5))),
}


def _power(a: float, b: float) -> float:
    if a == 0.0 and b < 0.0:
        raise _FormulaError("invalid power expression (0 to a negative power)")
    try:
        return math.pow(a, b)
    except ValueError:  # negative base, fractional exponent: LAMMPS gives nan
        return math.nan
    except OverflowError:
        return math.inf


class _Formula:
    """Recursive-descent evaluation of one LAMMPS formula (no eval()).

    Grammar, loosest first; every binary level groups left to right::

        or    := and ('||' and)*
        and   := eq ('&&' eq)*
        eq    := rel (('==' | '!=') rel)*
        rel   := add (('<' | '<=' | '>' | '>=') add)*
        add   := mul (('+' | '-') mul)*
        mul   := pow (('*' | '/' | '%') pow)*
        pow   := unary ('^' unary)*
        unary := ('-' | '!') unary | atom
        atom  := number | '(' or ')' | function '(' or (',' or)* ')' | constant | thermo keyword | v_name
    """

    def __init__(self, text: str, resolve: Callable[[str], float], ctx: EvalContext):
        self.text = text
        self.resolve = resolve
        self.ctx = ctx
        self.tokens: list[tuple[str, str]] = []
        pos = 0
        while pos < len(text):
            if text[pos:].strip() == "":
                break
            m = _FORMULA_TOKEN.match(text, pos)
            if m is None or m.end() == pos:
                raise _FormulaError(f"invalid syntax at '{text[pos:].strip()}'")
            kind = m.lastgroup
            self.tokens.append((kind, m.group(kind)))
            pos = m.end()
        self.i = 0

    def value(self) -> float:
        if not self.tokens:
            raise _FormulaError("empty formula")
        v = self._or()
        if self.i != len(self.tokens):
            raise _FormulaError(f"invalid syntax at '{self.tokens[self.i][1]}'")
        return v

    # helpers ---------------------------------------------------------------------------------------
    def _peek(self) -> str | None:
        return self.tokens[self.i][1] if self.i < len(self.tokens) and self.tokens[self.i][0] == "op" else None

    def _take(self, *ops: str) -> str | None:
        op = self._peek()
        if op in ops:
            self.i += 1
            return op
        return None

    def _expect(self, op: str) -> None:
        if self._take(op) is None:
            got = self.tokens[self.i][1] if self.i < len(self.tokens) else "the end"
            raise _FormulaError(f"expected '{op}' but found {got!r}")

    def _binary(self, sub: Callable[[], float], ops: dict[str, Callable[[float, float], float]]) -> float:
        v = sub()
        while (op := self._take(*ops)) is not None:
            v = ops[op](v, sub())
        return v

    # levels ----------------------------------------------------------------------------------------
    def _or(self) -> float:
        return self._binary(self._and, {"||": lambda a, b: float(a != 0.0 or b != 0.0)})

    def _and(self) -> float:
        return self._binary(self._eq, {"&&": lambda a, b: float(a != 0.0 and b != 0.0)})

    def _eq(self) -> float:
        return self._binary(self._rel, {"==": lambda a, b: float(a == b), "!=": lambda a, b: float(a != b)})

    def _rel(self) -> float:
        return self._binary(self._add, {"<": lambda a, b: float(a < b), "<=": lambda a, b: float(a <= b),
                                        ">": lambda a, b: float(a > b), ">=": lambda a, b: float(a >= b)})

    def _add(self) -> float:
        return self._binary(self._mul, {"+": lambda a, b: a + b, "-": lambda a, b: a - b})

    def _mul(self) -> float:
        def div(a: float, b: float) -> float:
            if b == 0.0:
                raise _FormulaError("divide by 0")
            return a / b

        def mod(a: float, b: float) -> float:
            if b == 0.0:
                raise _FormulaError("modulo 0")
            return math.fmod(a, b)

        return self._binary(self._pow, {"*": lambda a, b: a * b, "/": div, "%": mod})

    def _pow(self) -> float:
        return self._binary(self._unary, {"^": _power})

    def _unary(self) -> float:
        if self._take("-"):
            return -self._unary()
        if self._take("!"):
            return float(self._unary() == 0.0)
        return self._atom()

    def _atom(self) -> float:
        if self.i >= len(self.tokens):
            raise _FormulaError("the formula ends where a value is expected")
        kind, tok = self.tokens[self.i]
        self.i += 1
        if kind == "num":
            return float(tok)
        if kind == "op":
            if tok == "(":
                v = self._or()
                self._expect(")")
                return v
            raise _FormulaError(f"invalid syntax at '{tok}'" + (" (LAMMPS has no unary +)" if tok == "+" else ""))
        if self._peek() == "(":  # a function call
            if tok not in _FUNCTIONS:
                raise _FormulaError(f"function {tok}() is not supported; supported functions: {', '.join(_FUNCTIONS)}")
            nargs, fn = _FUNCTIONS[tok]
            self._expect("(")
            args = [self._or()]
            while self._take(","):
                args.append(self._or())
            self._expect(")")
            if len(args) != nargs:
                raise _FormulaError(f"function {tok}() takes {nargs} argument{'s' * (nargs > 1)}, got {len(args)}")
            return float(fn(*args))
        if tok.startswith("v_"):
            if "[" in tok:
                raise _FormulaError(f"{tok}: vector-style variable references are not supported")
            return self.resolve(tok[2:])
        if tok in _CONSTANTS:
            return _CONSTANTS[tok]
        if tok in _THERMO_KEYWORDS:
            c = self.ctx
            if not c.box:
                raise _FormulaError(f"thermo keyword '{tok}' used before the simulation box is defined "
                                    "(LAMMPS: variable evaluation before simulation box is defined)")
            if tok in ("step", "elapsed", "elaplong"):  # one run from step 0: elapsed steps = step
                return float(c.step)
            if tok == "dt":
                return c.dt
            if tok == "time":
                return c.step * c.dt
            if c.lattice is None:
                raise _FormulaError(f"thermo keyword '{tok}' needs a lattice command first")
            return c.lattice
        if tok[:2] in ("c_", "f_") or "[" in tok:
            raise _FormulaError(f"{tok}: compute, fix and vector references are not supported in formulas")
        raise _FormulaError(f"unknown word '{tok}' (pdjax formulas know numbers, v_name, the functions "
                            f"{', '.join(_FUNCTIONS)}, the constants {', '.join(_CONSTANTS)} and the thermo "
                            f"keywords {', '.join(_THERMO_KEYWORDS)})")


@dataclass
class Variable:
    """One LAMMPS variable: ``style`` equal (``value`` is the formula), string or index (the text)."""

    name: str
    style: str
    value: str
    line: int
    rest: tuple[str, ...] = ()  # index and loop styles: the values ``next`` moves to
    order: int = 0  # the order of the command that defined it (see Command.order)


class Variables:
    """The variables of a script, with LAMMPS's definition rules.

    ``equal`` and ``string`` definitions replace an earlier one of the same style; an ``index`` variable
    keeps its first definition (a second ``variable x index ...`` is ignored, as in LAMMPS); changing a
    variable's style is an error; ``delete`` removes one.
    """

    def __init__(self) -> None:
        self._vars: dict[str, Variable] = {}

    def __contains__(self, name: str) -> bool:
        return name in self._vars

    def __getitem__(self, name: str) -> Variable:
        return self._vars[name]

    def names(self) -> list[str]:
        return list(self._vars)

    def define(self, name: str, style: str, value: str, line: int, rest: Sequence[str] = (), order: int = 0) -> None:
        old = self._vars.get(name)
        if old is not None and old.style != style:
            raise _FormulaError(f"variable '{name}' is {old.style}-style (line {old.line}); "
                                f"LAMMPS cannot redefine it as {style}-style")
        if old is not None and style in ("index", "loop"):
            return
        self._vars[name] = Variable(name, style, value, line, tuple(rest), order)

    def next(self, name: str) -> bool:
        """LAMMPS ``next``: move an index or loop variable to its next value; False (and the variable
        deleted) when it had none left."""
        if name not in self._vars:
            raise _FormulaError(f"next {name}: variable '{name}' is not defined (an exhausted loop variable is deleted)")
        var = self._vars[name]
        if var.style not in ("index", "loop"):
            raise _FormulaError(f"next {name}: variable '{name}' is {var.style}-style; next moves index and loop "
                                "variables")
        if not var.rest:
            del self._vars[name]
            return False
        self._vars[name] = Variable(name, var.style, var.rest[0], var.line, var.rest[1:], var.order)
        return True

    def delete(self, name: str) -> None:
        self._vars.pop(name, None)

    def evaluate(self, name: str, ctx: EvalContext, _active: tuple[str, ...] = ()) -> float:
        """The numeric value of variable ``name`` now (``ctx``); string and index values must be numbers."""
        if name not in self._vars:
            raise _FormulaError(f"variable '{name}' is not defined")
        var = self._vars[name]
        if var.style != "equal":
            try:
                return float(var.value)
            except ValueError:
                raise _FormulaError(f"{var.style}-style variable '{name}' = {var.value!r} is not a number") from None
        if name in _active:
            raise _FormulaError(f"variable '{name}' refers to itself ({' -> '.join(_active + (name,))})")
        try:
            return _Formula(var.value, lambda n: self.evaluate(n, ctx, _active + (name,)), ctx).value()
        except _FormulaError as e:
            if str(e).startswith("variable '"):
                raise
            raise _FormulaError(f"variable '{name}' (line {var.line}) = '{var.value}': {e}") from None

    def formula(self, text: str, ctx: EvalContext) -> float:
        """Evaluate a formula that is not stored in a variable (``$(...)``)."""
        return _Formula(text, lambda n: self.evaluate(n, ctx), ctx).value()

    def substitution(self, name: str, ctx: EvalContext) -> str:
        """The text ``${name}`` or ``$x`` is replaced by: equal style evaluated and written ``%.15g``."""
        if name not in self._vars:
            raise _FormulaError(f"variable '{name}' is not defined (substitution of ${{{name}}})")
        var = self._vars[name]
        if var.style == "equal":
            return _c_format("%.15g", self.evaluate(name, ctx))
        return var.value


def _c_format(fmt: str, value: float) -> str:
    """C printf of one double for the formats LAMMPS scripts use (%g %f %e with width/precision)."""
    if not re.fullmatch(r"%[-+ 0#]*\d*(\.\d+)?[gGfFeE]", fmt):
        raise _FormulaError(f"format '{fmt}' is not supported (use %.Ng, %.Nf or %.Ne)")
    if math.isnan(value):
        return "nan"
    return fmt % value


def evaluate_formula(text: str, variables: Variables | dict[str, Any] | None = None, *, step: int = 0,
                     dt: float = DEFAULT_TIMESTEP_SI, lattice: float | None = None) -> float:
    """Evaluate a LAMMPS equal-style formula.  ``variables`` is a :class:`Variables` or a dict
    name -> number or formula string (equal style).  Raises LammpsInputError on any error."""
    if variables is None or isinstance(variables, dict):
        store = Variables()
        for k, v in (variables or {}).items():
            store.define(k, "equal", repr(float(v)) if isinstance(v, (int, float)) else str(v), 0)
        variables = store
    try:
        return variables.formula(text, EvalContext(step=step, dt=dt, lattice=lattice))
    except _FormulaError as e:
        raise LammpsInputError(f"formula '{text}': {e}") from None


# ==================================================================================================
# reading the script: lines, comments, substitution, words
# ==================================================================================================

def _logical_lines(text: str) -> Iterator[tuple[int, str]]:
    """(first line number, text) of each command line: '&' continuations joined, open \"\"\" quotes too."""
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        start = i + 1
        buf = lines[i]
        i += 1
        while True:
            if buf.count('"""') % 2 == 1 and i < len(lines):  # a triple-quoted word spans lines
                buf += "\n" + lines[i]
                i += 1
                continue
            stripped = buf.rstrip()
            if stripped.endswith("&"):  # LAMMPS removes the '&' and the line break
                buf = stripped[:-1]
                if i < len(lines):
                    buf += lines[i]
                    i += 1
                    continue
            break
        yield start, buf


def _quoted_spans(text: str) -> Iterator[tuple[int, int, bool]]:
    """Split ``text`` into (start, end, quoted) pieces; quotes are ''' '...' ''', "..." and \"\"\"...\"\"\".
    An unterminated quote runs to the end (the word splitter reports it)."""
    i, n, start = 0, len(text), 0
    while i < n:
        q = '"""' if text.startswith('"""', i) else text[i] if text[i] in "\"'" else None
        if q is None:
            i += 1
            continue
        if i > start:
            yield start, i, False
        j = text.find(q, i + len(q))
        end = n if j < 0 else j + len(q)
        yield i, end, True
        i = start = end
    if start < n:
        yield start, n, False


def _strip_comment(text: str) -> str:
    for a, b, quoted in _quoted_spans(text):
        if not quoted and "#" in text[a:b]:
            return text[: a + text[a:b].index("#")]
    return text


def _split_words(text: str) -> list[str]:
    words: list[str] = []
    i, n = 0, len(text)
    while i < n:
        if text[i].isspace():
            i += 1
            continue
        q = '"""' if text.startswith('"""', i) else text[i] if text[i] in "\"'" else None
        if q is not None:
            j = text.find(q, i + len(q))
            if j < 0:
                raise _FormulaError(f"unbalanced quote {q} in '{text.strip()}'")
            words.append(text[i + len(q): j])
            i = j + len(q)
            continue
        j = i
        while j < n and not text[j].isspace():
            j += 1
        words.append(text[i:j])
        i = j
    return words


def _matching_paren(text: str, open_at: int) -> int:
    depth = 0
    for k in range(open_at, len(text)):
        if text[k] == "(":
            depth += 1
        elif text[k] == ")":
            depth -= 1
            if depth == 0:
                return k
    raise _FormulaError(f"unbalanced parentheses in immediate variable '{text[open_at - 1:]}'")


def _substitute(text: str, variables: Variables, ctx: EvalContext) -> str:
    """Replace $x, ${name} and $(expr) outside quotes, as LAMMPS does before splitting a line into words."""
    out: list[str] = []
    for a, b, quoted in _quoted_spans(text):
        piece = text[a:b]
        if quoted or "$" not in piece:
            out.append(piece)
            continue
        i = 0
        while i < len(piece):
            ch = piece[i]
            if ch != "$":
                out.append(ch)
                i += 1
                continue
            if i + 1 >= len(piece):
                raise _FormulaError("a '$' ends the line: expected $x, ${name} or $(expression)")
            nxt = piece[i + 1]
            if nxt == "{":
                j = piece.find("}", i + 2)
                if j < 0:
                    raise _FormulaError(f"no closing '}}' in '{piece[i:]}'")
                out.append(variables.substitution(piece[i + 2: j], ctx))
                i = j + 1
            elif nxt == "(":
                j = _matching_paren(piece, i + 1)
                expr, fmt = piece[i + 2: j], "%.20g"
                if ":" in expr:
                    expr, fmt = expr.rsplit(":", 1)
                out.append(_c_format(fmt, variables.formula(expr, ctx)))
                i = j + 1
            elif nxt.isspace():
                raise _FormulaError("a '$' followed by a space: expected $x, ${name} or $(expression)")
            else:
                out.append(variables.substitution(nxt, ctx))
                i += 2
    return "".join(out)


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
        except _FormulaError as e:
            raise LammpsInputError(f"{self.source}: evaluating {value} at step {step}: {e}") from None

    def indenter_center(self, fix: IndentFix, step: int) -> tuple[float, ...]:
        """The centre of a sphere indenter (or a plane's position) at ``step``: its variables evaluated as
        LAMMPS does each step, plus step * dt * vel for the older ``vel`` keyword (runs start at step 0)."""
        vel = fix.vel if fix.geometry == "sphere" else (fix.vel["xyz".index(fix.axis)],) if fix.axis else ()
        return tuple(self.evaluate(v, step) + step * self.timestep * w for v, w in zip(fix.center, vel or (0.0,) * 3))


# ==================================================================================================
# the reader
# ==================================================================================================

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_INT = re.compile(r"[+-]?\d+")
_NAME = re.compile(r"[A-Za-z0-9_]+")


_MAX_COMMANDS = 200_000  # a label/jump loop that executes more commands is taken for an endless one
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
# Commands that may stand between two run commands: they change neither the physics nor the output frames.
_BETWEEN_RUNS = frozenset(set(_IGNORED) | {"variable", "print", "label", "jump", "next", "if", "include", "region",
                                           "group", "compute", "neighbor", "neigh_modify", "atom_modify", "run",
                                           "run_style"})
_DUMP_COLUMNS = ("id", "type", "mass", "x", "y", "z", "xu", "yu", "zu", "vx", "vy", "vz", "fx", "fy", "fz")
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
        return float(word)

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
        entries = list(_logical_lines(text))
        labels: dict[str, int] = {}
        for k, (_, raw) in enumerate(entries):
            w = _strip_comment(raw).split()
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
        body = _strip_comment(raw)
        if not body.strip():
            return
        source = " ".join(body.split())
        self.cmd = Command(line, body.split()[0], (), source, self.file, self.order)
        try:
            words = _split_words(_substitute(body, self.deck.variables, self.ctx()))
        except _FormulaError as e:
            raise self.error(str(e)) from None
        if not words:
            return
        self.order += 1
        if self.order > _MAX_COMMANDS:
            raise self.error(f"more than {_MAX_COMMANDS} commands executed: an endless label/jump loop? (a loop "
                             "ends when next finds its variable exhausted and the jump after it is skipped)")
        cmd = Command(line, words[0], tuple(words[1:]), source, self.file, self.order)
        self.cmd = cmd
        handler = self.handlers.get(cmd.name)
        if handler is None:
            raise self.error(f"unknown or unsupported LAMMPS command {cmd.name!r}; pdjax reads only these "
                             f"commands: {', '.join(SUPPORTED_COMMANDS)}")
        self.deck.commands.append(cmd)
        try:
            handler(cmd)
        except _FormulaError as e:
            raise self.error(str(e)) from None
        self.cmd = cmd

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
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            where = " or ".join(str(c) for c in candidates)
            raise self.error(f"include {word}: no such file (looked for {where}; pdjax reads include files "
                             "relative to the script's folder, then the working folder)")
        try:
            text = found.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise self.error(f"include {word}: cannot read {found}: {e}") from None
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
                text = _substitute(cond, self.deck.variables, self.ctx())  # quotes kept it from the line's pass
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
        text = _substitute(cmd.args[0], self.deck.variables, self.ctx())  # LAMMPS substitutes inside the quotes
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
        ncol = len(dp.columns)
        a = cmd.args[1:]
        new: dict[str, Any] = {}
        ignored: list[str] = []
        i = 0

        def fmt(word: str, what: str) -> str:
            if not _FORMAT.fullmatch(word):
                raise self.error(f"dump_modify format {what} {word!r}: pdjax writes one C format per column, "
                                 "%d or %i for integers and %g, %e or %f (with width and precision) for numbers")
            return word

        def value(k: str) -> str:
            if i + 1 >= len(a):
                raise self.error(f"dump_modify {k} needs a value")
            return a[i + 1]

        while i < len(a):
            k = a[i]
            if k == "format":
                sub = value(k)
                if sub == "none":
                    new.update(format_line=None, format_int=None, format_float=None, format_columns=())
                    i += 2
                    continue
                if i + 2 >= len(a):
                    raise self.error(f"dump_modify format {sub} needs a format")
                f = a[i + 2]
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
                i += 3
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
            v.define(name, "string", _substitute(rest[0], v, self.ctx()), cmd.line, order=o)  # substituted now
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
            width = len(str(hi)) if pad else 0
            values = [str(k).zfill(width) for k in range(lo, hi + 1)]
            v.define(name, "loop", values[0], cmd.line, values[1:], order=o)


#: Commands pdjax reads: those it acts on and those it accepts with a notice (IGNORED_COMMANDS); ``clear`` is refused.
SUPPORTED_COMMANDS: tuple[str, ...] = tuple(sorted({n[3:] for n in dir(_Reader) if n.startswith("_c_")} - {"clear"}
                                                   | set(_IGNORED)))
#: Commands accepted with one notice each, since pdjax has no such output or setting (the notice says why).
IGNORED_COMMANDS: tuple[str, ...] = tuple(sorted(_IGNORED))


def parse_lammps_text(text: str, source: str = "<script>", folder: str | Path | None = None) -> LammpsDeck:
    """Read a LAMMPS input script given as text; ``source`` names it in error messages; ``include FILE``
    reads FILE relative to ``folder`` (default: the working folder)."""
    return _Reader(source, Path(folder) if folder is not None else None).read(text)


def parse_lammps_script(path: str | Path) -> LammpsDeck:
    """Read a LAMMPS input script file into a :class:`LammpsDeck` (``include`` files relative to its folder)."""
    p = Path(path)
    if not p.is_file():
        raise LammpsInputError(f"LAMMPS script {str(p)!r} does not exist")
    return _Reader(p.name, p.parent, str(p.resolve())).read(p.read_text())


_LAMMPS_WORDS = frozenset(
    "units dimension boundary atom_style atom_modify variable lattice region create_box create_atoms read_data "
    "read_restart newton processors package suffix log echo include print clear pair_style pair_coeff neighbor "
    "neigh_modify mass timestep thermo thermo_style fix compute velocity group set run label shell comm_modify "
    "kspace_style bond_style".split()
)


def is_lammps_script(source: str | Path) -> bool:
    """Whether a scene argument names a LAMMPS input script: ``*.in``, ``in.*``, or a file whose first
    command is a LAMMPS command (``units si``, ``variable ...``)."""
    p = Path(source)
    if p.suffix == ".toml":
        return False
    if p.suffix == ".in" or p.name.startswith("in."):
        return True
    if not p.is_file():
        return False
    try:
        head = p.read_text(errors="replace")[:8192]
    except OSError:
        return False
    for _, raw in _logical_lines(head):
        words = _strip_comment(raw).split()
        if words:
            return words[0] in _LAMMPS_WORDS and (len(words) < 2 or words[1] != "=")
    return False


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
    from pdjax.simulation import velocity_field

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
                ramp = velocity_field([{**table, "sum": False}], x[m])[:, c]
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


def _plane_velocity_tables(v: np.ndarray, x: np.ndarray, a: float, limit: int = 64) -> list[dict] | None:
    """[[velocity]] tables that give every node its velocity ``v`` when each component is constant on the
    lattice planes across one axis: a ``set`` of the lowest planes' values, then for each change between
    two neighbouring planes a ramp (sum yes) from 0 to the change between them, where no node lies, which
    acts as a step.  None when ``v`` is not of that form or needs more than ``limit`` steps."""
    from pdjax.simulation import velocity_field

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
    if not np.allclose(velocity_field(tables, x), v, rtol=0.0, atol=1e-14 * scale):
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


def deck_to_scene_dict(deck: LammpsDeck) -> dict:
    """The pdjax scene table for a deck, or LammpsInputError listing every command pdjax cannot run yet.

    The atom set-up is replayed on the lattice points in script order (create_atoms, group, set,
    velocity), so that groups and ``set`` see the atoms that exist at their line, as in LAMMPS.
    Several run commands become one run of their summed steps when nothing between them changes the
    physics or the output frames.  ``deck.notes`` receives remarks (LAMMPS defaults that were used, empty
    groups, f/m boundaries); ``deck.notices`` also lists the commands after the last run.
    """
    issues = _Issues(deck)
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
    if at.velocities and clamps:
        from pdjax.scene import _region
        from pdjax.simulation import velocity_field

        held = np.zeros(len(x), bool)
        for c in clamps:
            held |= _region("clamp", c).inside(x, a)
        if np.any(velocity_field(at.velocities, x)[held]):
            issues.add(at.velocity_cmds[-1], "not supported yet: a nonzero initial velocity of nodes held by fix "
                                             "setforce 0 0 0 (LAMMPS moves them at it; pdjax holds them at rest)")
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
        "description": f"LAMMPS input script {d.source}, read by pdjax.lammps_input",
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
