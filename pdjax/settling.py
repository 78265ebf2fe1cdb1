"""Running until the hole has settled: the run length of a differentiable forward chosen from the runs
themselves (`pdjax.forward.Forward.settle`), rather than from the indenter's transit alone
(`pdjax.transit.hole_steps`).

Each parameter set runs through `pdjax run`'s run core in chunks; after each chunk the sharp
perforation radius of `pdjax.metrics` is read, and a run has settled once that radius holds for
``window`` checks.  The same runs size the forward's contact list (`pdjax.forward_sizing`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, NamedTuple, Sequence

import numpy as np

from pdjax import metrics, sizing
from pdjax.forward_sizing import SIZING_CHUNK, sized_copy
from pdjax.runner import Runner

if TYPE_CHECKING:
    from pdjax.forward import Forward

__all__ = ["SETTLE_EVERY", "SETTLE_WINDOW", "SettledRun", "Settling", "settle", "settled_at"]

SETTLE_EVERY = 50  # steps between radius checks of Forward.settle
SETTLE_WINDOW = 2  # checks the radius must hold for


def settled_at(steps: Sequence[int], radii: Sequence[float], window: int = SETTLE_WINDOW,
               earliest: int = 0) -> int | None:
    """The first check ``steps[i]`` (>= ``earliest``) whose radius, not 0, is also that of the next
    ``window`` checks: the rule of `Forward.settle`, which stops ``window`` checks later; None if none."""
    for i in range(len(radii) - window):
        if steps[i] >= earliest and radii[i] > 0 and len(set(radii[i:i + window + 1])) == 1:
            return int(steps[i])
    return None


class SettledRun(NamedTuple):
    """One theta's settling run: ``settled_at`` (the step from which the radius held, None when it
    still changed at the cap), ``stop`` (the step the run ended at), and the radius (m) after each
    chunk at ``steps``."""

    theta: dict
    settled_at: int | None
    stop: int
    steps: list
    radii: list


@dataclass(frozen=True)
class Settling:
    """What `Forward.settle` found: the horizon ``steps`` and each theta's `SettledRun`."""

    steps: int
    runs: list
    every: int
    window: int
    cap: int

    @property
    def settled(self) -> bool:
        """Every run settled before the cap."""
        return all(r.settled_at is not None for r in self.runs)

    def describe(self) -> str:
        parts = []
        for r in self.runs:
            what = ", ".join(f"{k} {_fmt(v)}" for k, v in r.theta.items()) or "the scene"
            when = (f"settled at step {r.settled_at} ({1e3 * r.radii[-1]:.3f} mm)" if r.settled_at is not None
                    else f"still changing at the cap, step {r.stop} ({1e3 * r.radii[-1]:.3f} mm)")
            parts.append(f"{what}: {when}")
        return (f"{self.steps} steps (the radius checked every {self.every} steps, settled when it holds for "
                f"{self.window} checks, cap {self.cap}): " + "; ".join(parts))


def _fmt(v) -> str:
    v = np.asarray(v, np.float64)
    return f"{float(v):g}" if v.ndim == 0 else "(" + ", ".join(f"{x:g}" for x in v.ravel()) + ")"


def _check(every: Any, window: Any, cap: Any) -> None:
    if not (isinstance(every, int) and every > 0 and isinstance(window, int) and window > 0):
        raise ValueError(f"every = {every!r}, window = {window!r}: must be positive integers (steps per check, "
                         "checks the radius must hold for)")
    if not (isinstance(cap, int) and cap >= every):
        raise ValueError(f"cap = {cap!r}: must be an integer >= every = {every}")


def _run_one(runner: Runner, fwd: "Forward", first: int, every: int, window: int, cap: int):
    """One theta's run, checked every ``every`` steps until its radius held or the cap: its last state,
    the checks' steps and radii, and whether it held."""
    g = fwd.geometry
    state = runner.start()
    steps, radii = [], []
    held = False
    while int(state.step) < cap and not held:
        state = runner.advance(state, min(every, cap - int(state.step)))
        dmg = np.asarray(runner.observe(state)["damage"], np.float64)
        x = g.x0 + np.asarray(state.u, np.float64).T
        steps.append(int(state.step))
        radii.append(metrics.perforation_radius(g.x0, x, dmg, g.spacing, g.thickness, g.axis))
        held = settled_at(steps[-window - 1:], radii[-window - 1:], window, first) is not None
    return state, steps, radii, held


def settle(fwd: "Forward", thetas: Sequence[Mapping[str, Any]], *, every: int = SETTLE_EVERY,
           window: int = SETTLE_WINDOW, cap: int | None = None, earliest: int | Sequence[int] = 0,
           margin: float = sizing.MARGIN) -> tuple["Forward", Settling]:
    """What `pdjax.forward.Forward.settle` does (see there): a copy of ``fwd`` that runs until the hole
    has settled at every theta, its contact list sized from the same runs, and what they found."""
    cap = fwd.steps if cap is None else cap
    _check(every, window, cap)
    thetas = list(thetas) or [{}]
    firsts = [int(earliest)] * len(thetas) if np.ndim(earliest) == 0 else [int(e) for e in earliest]
    if len(firsts) != len(thetas):
        raise ValueError(f"earliest has {len(firsts)} steps for {len(thetas)} thetas: give one, or one per theta")
    cfg, live, runs = fwd.config, [], []
    for theta, first in zip(thetas, firsts):
        runner = Runner(fwd.model, cfg, fwd.full_params(theta), fwd.v0)
        state, steps, radii, held = _run_one(runner, fwd, first, every, window, cap)
        cfg = runner.config  # the next run starts with the capacities this one grew to
        live.append((runner, state))
        runs.append(SettledRun(dict(theta), steps[-window - 1] if held else None, steps[-1], steps, radii))
    horizon = max(r.stop for r in runs)
    out = fwd.replace(steps=horizon, chunk=max(1, int(round(math.sqrt(horizon)))))
    if fwd.config.contact:  # runs that settled sooner go on to the horizon, for the contact list's size
        needs = []
        for runner, state in live:
            while int(state.step) < horizon:
                state = runner.advance(state, min(SIZING_CHUNK, horizon - int(state.step)))
            needs.append(np.asarray(state.contact.need))
            if runner.config.capacities.contact_fast:
                cfg = cfg.replace(contact_fast=runner.config.capacities.contact_fast)
        out = sized_copy(out, cfg, needs, thetas, margin)
    return out, Settling(steps=horizon, runs=runs, every=every, window=window, cap=cap)
