"""Sizing a differentiable forward's contact list beforehand, from runs through `pdjax run`'s run core.

The forward (`pdjax.forward`) is one compiled program with no Python between its chunks, so a contact
list that fills up cannot grow during its run.  `size_for` runs each parameter set once through
`pdjax.runner.Runner`, which reallocates a full list by redoing only the chunk that overflowed, and
gives the forward the capacities those runs needed (`pdjax.sizing.grown_capacities`).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from pdjax import sizing
from pdjax.model import Config
from pdjax.runner import Runner

if TYPE_CHECKING:
    from pdjax.forward import Forward

__all__ = ["SIZING_CHUNK", "size_for", "sized_copy", "sizing_key"]

SIZING_CHUNK = 50  # steps per chunk of the sizing runs (those of pdjax run's default output_every)


def sizing_key(thetas: Sequence[Mapping[str, Any]], margin: float) -> tuple:
    """What a sizing depends on besides the forward: the parameter sets, in any order, and the margin."""
    return (tuple(sorted(tuple(sorted((k, tuple(np.ravel(np.asarray(v, np.float64)).tolist())) for k, v in t.items()))
                         for t in list(thetas) or [{}])), float(margin))


def sized_copy(fwd: "Forward", config: Config, needs: Sequence[Any], thetas: Sequence[Mapping[str, Any]],
               margin: float) -> "Forward":
    """``fwd`` recompiled with ``config``'s capacities grown to ``margin`` times the largest of ``needs``
    (the runs' `pdjax.neighbor.ContactNeed`), marked as sized for ``thetas``."""
    grown = sizing.grown_capacities(config, np.max(np.asarray(needs), axis=0), fwd.model.n, margin)
    return dataclasses.replace(fwd.replace(config=grown), sized_key=sizing_key(thetas, margin))


def size_for(fwd: "Forward", thetas: Sequence[Mapping[str, Any]], margin: float = sizing.MARGIN, *,
             again: bool = False) -> "Forward":
    """What `pdjax.forward.Forward.sized_for` does (see there): one run per theta, then `sized_copy`."""
    cfg = fwd.config
    if not cfg.contact or cfg.contact_kernel == "compiled" or (fwd.sized_key == sizing_key(thetas, margin) and not again):
        return fwd  # no list to size, or sized for these runs already (by sized_for or settle)
    needs = []
    for theta in list(thetas) or [{}]:
        runner = Runner(fwd.model, cfg, fwd.full_params(theta), fwd.v0)
        state = runner.start()
        done = 0
        while done < fwd.steps:
            n = min(SIZING_CHUNK, fwd.steps - done)
            state = runner.advance(state, n)
            done += n
        cfg = runner.config  # the next run starts with the capacities this one grew to
        needs.append(np.asarray(state.contact.need))
    return sized_copy(fwd, cfg, needs, thetas, margin)
