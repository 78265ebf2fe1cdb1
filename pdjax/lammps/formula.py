"""LAMMPS formulas and variables: :class:`EvalContext`, the formula evaluator (:func:`evaluate_formula`,
following LAMMPS's operator rules: see :mod:`pdjax.lammps`) and the variable table :class:`Variables`
with LAMMPS's definition rules (equal, string, index and loop styles)."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from pdjax.lammps.errors import LammpsInputError, FormulaError

# LAMMPS's default timestep (LAMMPS manual, `units` command: si has a default timestep of 1e-8 s).
DEFAULT_TIMESTEP_SI = 1.0e-8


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
        raise FormulaError("sqrt of a negative value")
    return math.sqrt(x)


def _f_log(base10: bool) -> Callable[[float], float]:
    def f(x: float) -> float:
        if x <= 0.0:
            raise FormulaError("log of a zero or negative value")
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
            raise FormulaError(f"{name} of a value outside [-1, 1]")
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
        raise FormulaError("invalid power expression (0 to a negative power)")
    try:
        return math.pow(a, b)
    except ValueError:  # negative base, fractional exponent: LAMMPS gives nan
        return math.nan
    except OverflowError:
        return math.inf


# The evaluator recurses about 16 Python frames per level of parentheses, function call or sign, so
# the levels are capped well inside Python's recursion limit (scripts nest a few).
MAX_NESTING = 32


class _Formula:
    """Recursive-descent evaluation of one LAMMPS formula (no eval()), at most `MAX_NESTING` levels deep.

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
                raise FormulaError(f"invalid syntax at '{text[pos:].strip()}'")
            kind = m.lastgroup
            self.tokens.append((kind, m.group(kind)))
            pos = m.end()
        self.i = 0
        self.depth = 0  # levels of parentheses, function calls and signs open now

    def value(self) -> float:
        if not self.tokens:
            raise FormulaError("empty formula")
        v = self._or()
        if self.i != len(self.tokens):
            raise FormulaError(f"invalid syntax at '{self.tokens[self.i][1]}'")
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
            raise FormulaError(f"expected '{op}' but found {got!r}")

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
                raise FormulaError("divide by 0")
            return a / b

        def mod(a: float, b: float) -> float:
            if b == 0.0:
                raise FormulaError("modulo 0")
            return math.fmod(a, b)

        return self._binary(self._pow, {"*": lambda a, b: a * b, "/": div, "%": mod})

    def _pow(self) -> float:
        return self._binary(self._unary, {"^": _power})

    def _nested(self, sub: Callable[[], float]) -> float:
        """``sub()`` one level deeper, refused past `MAX_NESTING` (before Python's recursion limit)."""
        self.depth += 1
        if self.depth > MAX_NESTING:
            raise FormulaError(f"nests more than {MAX_NESTING} levels of parentheses, function calls or signs; "
                                "split it into several variables")
        v = sub()
        self.depth -= 1
        return v

    def _unary(self) -> float:
        if self._take("-"):
            return -self._nested(self._unary)
        if self._take("!"):
            return float(self._nested(self._unary) == 0.0)
        return self._atom()

    def _atom(self) -> float:
        if self.i >= len(self.tokens):
            raise FormulaError("the formula ends where a value is expected")
        kind, tok = self.tokens[self.i]
        self.i += 1
        if kind == "num":
            return float(tok)
        if kind == "op":
            if tok == "(":
                v = self._nested(self._or)
                self._expect(")")
                return v
            raise FormulaError(f"invalid syntax at '{tok}'" + (" (LAMMPS has no unary +)" if tok == "+" else ""))
        if self._peek() == "(":  # a function call
            if tok not in _FUNCTIONS:
                raise FormulaError(f"function {tok}() is not supported; supported functions: {', '.join(_FUNCTIONS)}")
            nargs, fn = _FUNCTIONS[tok]
            self._expect("(")
            args = [self._nested(self._or)]
            while self._take(","):
                args.append(self._nested(self._or))
            self._expect(")")
            if len(args) != nargs:
                raise FormulaError(f"function {tok}() takes {nargs} argument{'s' * (nargs > 1)}, got {len(args)}")
            return float(fn(*args))
        if tok.startswith("v_"):
            if "[" in tok:
                raise FormulaError(f"{tok}: vector-style variable references are not supported")
            return self.resolve(tok[2:])
        if tok in _CONSTANTS:
            return _CONSTANTS[tok]
        if tok in _THERMO_KEYWORDS:
            c = self.ctx
            if not c.box:
                raise FormulaError(f"thermo keyword '{tok}' used before the simulation box is defined "
                                    "(LAMMPS: variable evaluation before simulation box is defined)")
            if tok in ("step", "elapsed", "elaplong"):  # one run from step 0: elapsed steps = step
                return float(c.step)
            if tok == "dt":
                return c.dt
            if tok == "time":
                return c.step * c.dt
            if c.lattice is None:
                raise FormulaError(f"thermo keyword '{tok}' needs a lattice command first")
            return c.lattice
        if tok[:2] in ("c_", "f_") or "[" in tok:
            raise FormulaError(f"{tok}: compute, fix and vector references are not supported in formulas")
        raise FormulaError(f"unknown word '{tok}' (pdjax formulas know numbers, v_name, the functions "
                            f"{', '.join(_FUNCTIONS)}, the constants {', '.join(_CONSTANTS)} and the thermo "
                            f"keywords {', '.join(_THERMO_KEYWORDS)})")


@dataclass(frozen=True)
class LoopValues(Sequence[str]):
    """The values a loop variable's ``next`` moves to: ``lo`` to ``hi``, zero-padded to ``width``, each
    made when asked for, so that ``variable i loop 1000000000`` holds two numbers, not a billion strings
    (the reader's command budget then stops such a loop, saying why)."""

    lo: int
    hi: int
    width: int = 0

    def __len__(self) -> int:
        return max(self.hi - self.lo + 1, 0)

    def __getitem__(self, i):
        if isinstance(i, slice):  # next takes rest[1:]
            start, stop, step = i.indices(len(self))
            if step != 1:
                raise ValueError("LoopValues slices step by 1")
            return LoopValues(self.lo + start, self.lo + max(stop, start) - 1, self.width)
        k = i + len(self) if i < 0 else i
        if not 0 <= k < len(self):
            raise IndexError(i)
        return str(self.lo + k).zfill(self.width)


@dataclass
class Variable:
    """One LAMMPS variable: ``style`` equal (``value`` is the formula), string or index (the text)."""

    name: str
    style: str
    value: str
    line: int
    rest: Sequence[str] = ()  # index and loop styles: the values ``next`` moves to (a tuple, or LoopValues)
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
            raise FormulaError(f"variable '{name}' is {old.style}-style (line {old.line}); "
                                f"LAMMPS cannot redefine it as {style}-style")
        if old is not None and style in ("index", "loop"):
            return
        self._vars[name] = Variable(name, style, value, line, rest if isinstance(rest, LoopValues) else tuple(rest),
                                    order)

    def next(self, name: str) -> bool:
        """LAMMPS ``next``: move an index or loop variable to its next value; False (and the variable
        deleted) when it had none left."""
        if name not in self._vars:
            raise FormulaError(f"next {name}: variable '{name}' is not defined (an exhausted loop variable is deleted)")
        var = self._vars[name]
        if var.style not in ("index", "loop"):
            raise FormulaError(f"next {name}: variable '{name}' is {var.style}-style; next moves index and loop "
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
            raise FormulaError(f"variable '{name}' is not defined")
        var = self._vars[name]
        if var.style != "equal":
            try:
                return float(var.value)
            except ValueError:
                raise FormulaError(f"{var.style}-style variable '{name}' = {var.value!r} is not a number") from None
        if name in _active:
            raise FormulaError(f"variable '{name}' refers to itself ({' -> '.join(_active + (name,))})")
        try:
            return _Formula(var.value, lambda n: self.evaluate(n, ctx, _active + (name,)), ctx).value()
        except FormulaError as e:
            if str(e).startswith("variable '"):
                raise
            raise FormulaError(f"variable '{name}' (line {var.line}) = '{_brief(var.value)}': {e}") from None
        except RecursionError:  # variables that refer to variables, each nested within MAX_NESTING
            chain = _active + (name,)
            shown = chain if len(chain) <= 6 else chain[:3] + ("...",) + chain[-2:]
            raise FormulaError(f"variable '{name}' (line {var.line}) = '{_brief(var.value)}': a chain of "
                                f"{len(chain)} variables referring to each other ({' -> '.join(shown)}) nests too "
                                "deeply to evaluate; refer through fewer variables") from None

    def formula(self, text: str, ctx: EvalContext) -> float:
        """Evaluate a formula that is not stored in a variable (``$(...)``)."""
        return _Formula(text, lambda n: self.evaluate(n, ctx), ctx).value()

    def substitution(self, name: str, ctx: EvalContext) -> str:
        """The text ``${name}`` or ``$x`` is replaced by: equal style evaluated and written ``%.15g``."""
        if name not in self._vars:
            raise FormulaError(f"variable '{name}' is not defined (substitution of ${{{name}}})")
        var = self._vars[name]
        if var.style == "equal":
            return c_format("%.15g", self.evaluate(name, ctx))
        return var.value


def _brief(text: str, keep: int = 80) -> str:
    """``text`` cut to ``keep`` characters for a message."""
    return text if len(text) <= keep else f"{text[:keep]}... ({len(text)} characters)"


def c_format(fmt: str, value: float) -> str:
    """C printf of one double for the formats LAMMPS scripts use (%g %f %e with width/precision)."""
    if not re.fullmatch(r"%[-+ 0#]*\d*(\.\d+)?[gGfFeE]", fmt):
        raise FormulaError(f"format '{fmt}' is not supported (use %.Ng, %.Nf or %.Ne)")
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
    except FormulaError as e:
        raise LammpsInputError(f"formula '{text}': {e}") from None
