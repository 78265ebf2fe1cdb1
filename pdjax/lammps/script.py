"""Reading a LAMMPS script's text as LAMMPS does before it executes a command: logical lines (``&``
continuations, triple-quoted words across lines), ``#`` comments outside quotes, quoted words, and the
``$x``, ``${name}`` and ``$(expr)`` substitutions; :func:`is_lammps_script` tells a LAMMPS input script
from a pdjax scene file.  The commands themselves (``include``, ``label``/``jump``/``next`` loops,
``if``) are executed by :mod:`pdjax.lammps.reader`."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

from pdjax.lammps.errors import LammpsInputError, FormulaError
from pdjax.lammps.formula import EvalContext, Variables, c_format

# ==================================================================================================
# reading the script: the file's text, lines, comments, substitution, words
# ==================================================================================================

BOM = "\ufeff"  # Windows editors start UTF-8 files with it; LAMMPS would take it for part of the first command


def script_text(data: bytes, name: str) -> str:
    """The text of a script file's bytes: UTF-8 without a leading byte-order mark; a file that is not
    text (NUL bytes: a binary, a dump, a restart file) or not UTF-8 raises LammpsInputError naming it."""
    if b"\0" in data:
        raise LammpsInputError(f"LAMMPS script {name!r} is not a text file (it holds NUL bytes: a binary, restart or "
                               "compressed file?); give the input script")
    try:
        return data.decode("utf-8").removeprefix(BOM)
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise LammpsInputError(f"LAMMPS script {name!r} is not UTF-8 text (byte {data[e.start]:#04x} on line {line}); "
                               "save it as UTF-8 (or, if it is no input script, give the script)") from None


def read_script(path: str | Path, name: str | None = None) -> str:
    """`script_text` of the file at ``path`` (``name``: as the messages call it, default the path)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise LammpsInputError(f"LAMMPS script {name or str(p)!r}: cannot read it ({e.strerror or e})") from None
    return script_text(data, name or str(p))


def read_special(path: str | Path, name: str) -> str:
    """The text of an existing path that is no regular file: a character device that reads empty at once
    (/dev/null) is an empty script; a folder, a FIFO (whose read waits for a writer), a socket or a device
    that gives data or would block is refused, saying what it is."""
    p = Path(path)
    mode = p.stat().st_mode
    kind = ("a folder" if stat.S_ISDIR(mode) else "a FIFO (named pipe)" if stat.S_ISFIFO(mode)
            else "a socket" if stat.S_ISSOCK(mode) else "a block device" if stat.S_ISBLK(mode) else None)
    if kind is None and stat.S_ISCHR(mode):
        try:  # non-blocking: a terminal must not wait for typing
            fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK)
            try:
                if os.read(fd, 1) == b"":
                    return ""
            finally:
                os.close(fd)
        except OSError:
            pass
        kind = "a character device that does not read empty"
    raise LammpsInputError(f"{name!r} is {kind or 'not a regular file'}, not a script file; pdjax includes regular "
                           "files (and /dev/null, as an empty one)")


def logical_lines(text: str) -> Iterator[tuple[int, str]]:
    """(first line number, text) of each command line: '&' continuations joined, open \"\"\" quotes too."""
    for first, _, buf in line_spans(text):
        yield first + 1, buf


def line_spans(text: str) -> Iterator[tuple[int, int, str]]:
    """(first, last line index from 0, text) of each command line, as `logical_lines` joins them."""
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        start = i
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
        yield start, i - 1, buf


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


def strip_comment(text: str) -> str:
    for a, b, quoted in _quoted_spans(text):
        if not quoted and "#" in text[a:b]:
            return text[: a + text[a:b].index("#")]
    return text


def split_words(text: str) -> list[str]:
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
                raise FormulaError(f"unbalanced quote {q} in '{text.strip()}'")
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
    raise FormulaError(f"unbalanced parentheses in immediate variable '{text[open_at - 1:]}'")


def substitute(text: str, variables: Variables, ctx: EvalContext) -> str:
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
                raise FormulaError("a '$' ends the line: expected $x, ${name} or $(expression)")
            nxt = piece[i + 1]
            if nxt == "{":
                j = piece.find("}", i + 2)
                if j < 0:
                    raise FormulaError(f"no closing '}}' in '{piece[i:]}'")
                out.append(variables.substitution(piece[i + 2: j], ctx))
                i = j + 1
            elif nxt == "(":
                j = _matching_paren(piece, i + 1)
                expr, fmt = piece[i + 2: j], "%.20g"
                if ":" in expr:
                    expr, fmt = expr.rsplit(":", 1)
                out.append(c_format(fmt, variables.formula(expr, ctx)))
                i = j + 1
            elif nxt.isspace():
                raise FormulaError("a '$' followed by a space: expected $x, ${name} or $(expression)")
            else:
                out.append(variables.substitution(nxt, ctx))
                i += 2
    return "".join(out)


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
        with p.open("rb") as f:
            head = f.read(8192).decode("utf-8", errors="replace").removeprefix(BOM)
    except OSError:
        return False
    for _, raw in logical_lines(head):
        words = strip_comment(raw).split()
        if words:
            return words[0] in _LAMMPS_WORDS and (len(words) < 2 or words[1] != "=")
    return False
