"""The files a command reads and writes, checked before any work starts.

A run that finds out after minutes of set-up (or a calibration after an hour of fitting) that it
cannot write its output has wasted that time, and one that writes over its own input has destroyed
it. So every path is checked first, and each problem raises `PathError` with a message that names the
option the path came from, the path, and what to do.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable


class PathError(ValueError):
    """A path cannot be used as given; the message names the option, the path and the remedy."""


def _same(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _key(p: Path) -> str:
    return os.path.normcase(os.path.abspath(p))


def input_file(path: str | Path, what: str) -> Path:
    """``path`` as an existing, readable regular file (a pipe would wait for a writer for ever)."""
    if str(path).strip() == "":
        raise PathError(f"{what}: the path is empty; give a file")
    p = Path(path)
    try:
        if p.is_dir():
            raise PathError(f"{what}: {str(p)!r} is a directory, not a file")
        if not p.exists():
            raise PathError(f"{what}: {str(p)!r} does not exist")
        if not p.is_file():
            raise PathError(f"{what}: {str(p)!r} is not a regular file (a pipe, socket or device); give a file")
        if not os.access(p, os.R_OK):
            raise PathError(f"{what}: {str(p)!r} cannot be read (permission denied)")
    except OSError as e:  # a name too long, a loop of symbolic links
        raise PathError(f"{what}: {_short(p)}: {e.strerror}") from None
    return p


def _short(p: Path) -> str:
    text = str(p)
    return repr(text if len(text) <= 80 else text[:40] + "..." + text[-30:])


def read_text(path: str | Path, what: str) -> str:
    """The contents of text file ``path``, which must be UTF-8; a leading byte-order mark (which some
    editors on Windows write, and tomllib refuses) is dropped."""
    p = input_file(path, what)
    data = p.read_bytes()
    try:
        return data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise PathError(f"{what}: {str(p)!r} is not UTF-8 text (byte {data[e.start]:#04x} on line {line}); "
                        "save it as UTF-8") from None


def output_file(path: str | Path, what: str, *, inputs: Iterable[str | Path] = (),
                others: Iterable[tuple[str, str | Path]] = (), example: str = "run.h5") -> Path:
    """`_output_file`, with the system's refusals (a name too long, a loop of symbolic links) as a PathError;
    ``example``: a file name the messages suggest inside a folder given instead of a file."""
    try:
        return _output_file(path, what, inputs=inputs, others=others, example=example)
    except OSError as e:
        raise PathError(f"{what}: {_short(Path(path))}: {e.strerror}") from None


def _output_file(path: str | Path, what: str, *, inputs: Iterable[str | Path] = (),
                 others: Iterable[tuple[str, str | Path]] = (), example: str = "run.h5") -> Path:
    """``path`` as a file this command may create or replace: its folder exists and is writable, it is
    not a directory, not one of ``inputs`` (the files the command reads), and not the path of another
    output in ``others`` ((option, path) pairs)."""
    if str(path).strip() == "":
        raise PathError(f"{what}: the path is empty; give a file name")
    if isinstance(path, str) and path.endswith(("/", os.sep)):  # Path() would drop the slash and write a file
        raise PathError(f"{what}: {path!r} names a folder (it ends with '/'); give a file name inside it, "
                        f"e.g. {path + example!r}")
    p = Path(path)
    if p.is_dir():
        raise PathError(f"{what}: {str(p)!r} is a directory; give a file name inside it, e.g. {str(p / example)!r}")
    parent = p.parent if str(p.parent) else Path(".")
    for up in [parent, *parent.parents]:  # the first ancestor that exists must be a folder
        if up.exists():
            if not up.is_dir():
                raise PathError(f"{what}: {str(p)!r} lies under {str(up)!r}, which is a file, not a folder")
            break
    if not parent.is_dir():
        raise PathError(f"{what}: the folder {str(parent)!r} of {str(p)!r} does not exist; create it first "
                        f"(mkdir -p {parent})")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise PathError(f"{what}: {str(p)!r} cannot be written (permission denied); choose another place")
    _probe(parent, p, what)
    for src in inputs:
        s = Path(src)
        if _key(s) == _key(p) or _same(s, p):
            raise PathError(f"{what}: {str(p)!r} is an input of this command; writing it would destroy it. "
                            "Give another output path")
    for option, other in others:
        if other is not None and (_key(Path(other)) == _key(p) or _same(Path(other), p)):
            raise PathError(f"{what} and {option} are the same file {str(p)!r}; give each its own path")
    return p


def _probe(folder: Path, p: Path, what: str) -> None:
    """Create and remove a file in ``folder``: permissions alone do not tell (root passes every access
    test, yet cannot create files under /proc or on a read-only file system)."""
    probe = folder / f".pdjax-probe-{os.getpid()}"
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600))
    except FileExistsError:  # not ours to remove; the folder takes new entries or the name would be free
        return
    except OSError as e:
        raise PathError(f"{what}: {str(p)!r} cannot be written (creating a file in {str(folder)!r}: {e.strerror}); "
                        "choose another place") from None
    try:
        os.unlink(probe)
    except OSError:
        pass


def script_inputs(script: str | Path, deck) -> list[Path]:
    """The files a LAMMPS script reads: itself and each file it ``include``s, found as
    `pdjax.lammps` finds them (an absolute path; else the script's folder, then the working folder),
    so that no output is written over one of them.  ``deck`` is the script's parsed `LammpsDeck`."""
    p = Path(script)
    found = [p]
    for cmd in deck.commands:
        if cmd.name != "include" or not cmd.args:
            continue
        word = Path(cmd.args[0])
        candidates = [word] if word.is_absolute() else [p.parent / word, Path.cwd() / word]
        hit = next((c for c in candidates if c.is_file()), None)
        if hit is not None:
            found.append(hit)
    return found
