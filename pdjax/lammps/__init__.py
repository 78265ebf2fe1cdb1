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

Modules: :mod:`~pdjax.lammps.script` (lines, comments, quoted words, ``$`` substitution),
:mod:`~pdjax.lammps.formula` (formulas and variables), :mod:`~pdjax.lammps.deck` (the records),
:mod:`~pdjax.lammps.reader` (the command reader), :mod:`~pdjax.lammps.convert` (deck to scene),
:mod:`~pdjax.lammps.errors`.  Running LAMMPS itself, for the validation against it, is
:mod:`pdjax.validation.lammps_run` (``run_lammps``, ``lammps_available``).
"""

from __future__ import annotations

from pdjax.lammps.convert import deck_to_scene_dict, load_lammps_script, scene_from_deck
from pdjax.lammps.deck import LammpsDeck
from pdjax.lammps.errors import LammpsInputError
from pdjax.lammps.formula import EvalContext, Variables, evaluate_formula
from pdjax.lammps.reader import (
    IGNORED_COMMANDS,
    SUPPORTED_COMMANDS,
    parse_lammps_script,
    parse_lammps_text,
)
from pdjax.lammps.script import is_lammps_script

__all__ = [
    "LammpsInputError", "LammpsDeck", "EvalContext", "Variables", "SUPPORTED_COMMANDS", "IGNORED_COMMANDS",
    "parse_lammps_script", "parse_lammps_text", "deck_to_scene_dict", "load_lammps_script",
    "is_lammps_script", "evaluate_formula", "scene_from_deck",
]
