"""The contact list's array sizes (`pdjax.neighbor`): a scene's first ones, and how every driver grows them.

The run core (`pdjax.runner`) grows them when a list overflows, the pure forward (`pdjax.forward`)
sizes them beforehand for its batch, and a resume checks a stored state's against them
(`pdjax.simulation`): all by the rules here.  A capacity only pads arrays, so no value of theirs
changes a result.
"""

from __future__ import annotations

import math

from pdjax import neighbor
from pdjax.model import Capacities, Config

MARGIN = 1.5  # grown capacities hold this many times what a list needed


def contact_capacities(scene, n_nodes: int) -> Capacities:
    """The contact list's first array sizes for ``n_nodes`` nodes (`pdjax.neighbor`) of ``scene`` (a
    `pdjax.scene.Scene`): its [contact] capacities, and rows for a sixteenth of the nodes."""
    rows = min(max(64, n_nodes // 16), n_nodes)
    auto = scene.contact.fast == "auto"
    fast = 0 if auto else min(scene.contact.fast, n_nodes - 1)
    return Capacities(contact_capacity=scene.contact.capacity, cell_capacity=scene.contact.cell_capacity,
                      contact_rows=rows, contact_fast=fast, contact_active=max(16, rows // 4),
                      contact_fast_active=max(8, fast // 8), contact_fast_auto=min(256, n_nodes // 16) if auto else 0)


def ladder(n: int) -> int:
    """The smallest of 1, 2, 3, 4, 6, 8, 12, 16, 24, ... (2^k and 3 x 2^k) that is >= n.

    Grown capacities take these values only, so runs of one scene (the members of an ensemble, a sweep,
    a notebook's reruns) that overflow at slightly different sizes ask for the same shapes, and find
    their compiled programs in the cache instead of compiling 3-4 s per size (measured without the
    ladder: 8 compilations, 31 s of a 47 s run at 0.5 mm).  A capacity only pads: the results are the
    same bits."""
    if n <= 2:
        return max(n, 1)
    p = 1 << (n - 1).bit_length()  # the power of 2 at or above n
    return 3 * p // 4 if 3 * p // 4 >= n else p


def grown_capacities(config: Config, need, n_nodes: int, margin: float = MARGIN) -> Config:
    """``config`` with every contact-list capacity at least ``margin`` times what ``need`` (a list's
    `pdjax.neighbor.ContactNeed`, or its values in that order, the largest over a batch) asks for,
    rounded up to the `ladder`; rows are capped at the node count.  The one rule every driver uses
    when a list overflowed or is sized beforehand."""
    need = neighbor.ContactNeed(*[int(v) for v in need])
    grow = lambda have, want: max(have, ladder(int(math.ceil(want * margin)) + 1))  # noqa: E731
    new = {k: grow(getattr(config.capacities, k), v) for k, v in need._asdict().items()}
    cap = {"contact_rows": n_nodes, "contact_active": n_nodes, "contact_fast_active": config.capacities.contact_fast}
    return config.replace(**{k: min(v, cap[k]) if k in cap else v for k, v in new.items()})


def fast_if_due(config: Config, builds: int, steps: int, need) -> Config | None:
    """The config with the fast nodes' search switched on, when the scene leaves it to pdjax ("auto")
    and the last ``steps`` rebuilt the list ``builds`` times: more than one step in four, with more
    than 512 mobile rows (then a build costs about two plain steps or more, measured on plate-impact,
    while on lammps-example, 164 builds in 1000 steps of a few hundred rows, the search would cost
    more than it saves).  None when nothing changes."""
    cap = config.capacities
    if cap.contact_fast or not cap.contact_fast_auto or 4 * builds <= steps or int(neighbor.ContactNeed(*need).contact_rows) <= 512:
        return None
    k = cap.contact_fast_auto
    return config.replace(contact_fast=k, contact_fast_active=max(cap.contact_fast_active, k // 8))


def largest(n_nodes: int) -> int:
    """The largest capacity the rules grow to for ``n_nodes`` nodes: a need of every node, with the margin."""
    return ladder(math.ceil(MARGIN * n_nodes) + 1)
