"""The errors of :mod:`pdjax.lammps`: :class:`LammpsInputError` (a script pdjax cannot read or run) and the
internal ``FormulaError`` (a formula or variable failed; the reader adds the line and the command)."""

from __future__ import annotations

from collections.abc import Sequence

from pdjax.scene import SceneError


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


class FormulaError(Exception):
    """A formula could not be evaluated; the caller adds the line and the command."""
