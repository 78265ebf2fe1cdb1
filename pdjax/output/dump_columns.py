"""The columns and formats a LAMMPS-style text dump may have, and the check of a scene's dump settings.

Apart from the writer (`pdjax.output.dump`), so that the scene can check its ``[output]`` fields
without importing the writer (which needs the set-up's node types).
"""

from __future__ import annotations

import re

__all__ = ["COLUMNS", "DEFAULT_COLUMNS", "default_format", "settings_error"]

#: The column names a dump may hold besides ``c_NAME`` (the damage).
COLUMNS = ("id", "type", "mass", "x", "y", "z", "xu", "yu", "zu", "vx", "vy", "vz", "fx", "fy", "fz")
DEFAULT_COLUMNS = "id type x y z c_damage"
INT_COLUMNS = ("id", "type")
_FORMAT = re.compile(r"%[-+ 0#]*\d*(?:\.\d+)?(?:l|ll)?[dieEfFgG]")
_NAME = re.compile(r"c_[A-Za-z0-9_]+")


def default_format(col: str) -> str:
    return "%d" if col in INT_COLUMNS else "%.8g" if col.startswith("c_") else "%.10g"


def settings_error(columns: str, fmt: str | None) -> str | None:
    """What is wrong with ``output.dump_columns`` / ``output.dump_format`` (a message naming the field,
    the value and what is allowed), or None."""
    cols = columns.split()
    if not cols:
        return f"scene field 'output.dump_columns' = {columns!r}: must name at least one column"
    bad = [c for c in cols if c not in COLUMNS and not _NAME.fullmatch(c)]
    if bad:
        return (f"scene field 'output.dump_columns' = {columns!r}: unknown column {bad[0]!r}; allowed: "
                f"{', '.join(COLUMNS)} and c_NAME (the damage, written under that name)")
    if len([c for c in cols if c.startswith("c_")]) > 1 or len(set(cols)) != len(cols):
        return f"scene field 'output.dump_columns' = {columns!r}: a column is named twice (one c_NAME at most)"
    if fmt is None:
        return None
    words = fmt.split()
    if len(words) != len(cols):
        return (f"scene field 'output.dump_format' = {fmt!r}: {len(words)} formats for the {len(cols)} columns "
                f"{columns!r}; give one per column")
    wrong = [w for w in words if not _FORMAT.fullmatch(w)]
    if wrong:
        return (f"scene field 'output.dump_format' = {fmt!r}: {wrong[0]!r} is not one C format; allowed: %d or %i "
                "(integers), %g, %e, %f with optional flags, width and precision, e.g. %20.15g")
    return None
