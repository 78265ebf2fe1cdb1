"""Twin experiments: targets that the sharp model (LAMMPS's semantics) made at known parameters.

A twin experiment calibrates against radii the model itself gave at a known truth, so that the error of
the answer, and whether the reported uncertainty covers the truth, can be measured.

    from inverse.twin import sharp_forward, twin_targets
    ref = sharp_forward(["target.radius=0.006"], steps=316)     # the sharp model of a scene
    targets = twin_targets(spec, ref)                 # a file's targets, made by a sharp model at its [truth]

`twin_targets` is how examples/twin.toml's radii were made: each the mean over impact points K+1..2K of
`pdjax.impact_points`, while the model's own ensemble uses points 1..K, so the targets carry a lattice
scatter of their own, as a measurement by another code or an experiment would.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import jax.numpy as jnp
import numpy as np

import pdjax
from inverse.spec import Spec
from inverse.targets import Target
from pdjax.forward import Forward, make_forward
from pdjax.smooth_metrics import Temperatures

HISTORY_SHARE = 0.01  # a history target's windows run while each does at least this share of the work


def sharp_forward(overrides: Sequence[str], steps: int, scene: str = "plate-impact") -> Forward:
    """The sharp model (sharp damage, the metrics at temperature 0: what LAMMPS computes) of ``scene`` with
    the scene ``overrides``, over ``steps`` steps.  The scene's alpha is set to 0.25 so that the s0 history
    of Eq. 8 is compiled in (plate-impact's own alpha, 0, leaves it out); alpha is then a parameter that
    ``theta`` sets like s00."""
    sim = pdjax.setup(pdjax.load_scene(scene, list(overrides) + ["material.alpha=0.25"]))
    return make_forward(sim, steps=steps, damage="sharp", temperatures=Temperatures(0.0, 0.0, 0.0))


def twin_targets(spec: Spec, reference: Forward, truth: Mapping[str, float] | None = None, history_every: int = 0,
                 history_end: int | None = None) -> list[Target]:
    """The targets of the calibration file ``spec`` with the radii of the sharp model ``reference`` at
    ``truth`` (default the file's [truth]), all in one compiled call.  With ``impact_points = K`` each
    radius is the mean over impact points K+1..2K (the model's own ensemble uses 1..K); with
    ``impact_points = "scene"`` it is the radius at the scene's own impact point (the model's: a centred
    twin is exact at its truth).  Each target keeps its file's overrides, label and radius sigma.

    With ``history_every`` > 0 each target also gives that mean's absorbed-energy history, at every
    ``history_every``-th step while a window does at least ``HISTORY_SHARE`` (1 %) of the final work,
    and no later than ``history_end`` (the smooth model's horizon)."""
    k = spec.impact_points
    truth = spec.truth if truth is None else truth
    if k == "scene":  # the model's own impact point, as a centred LAMMPS run shares the model's lattice
        k, runs = 1, [{**t.overrides, **truth} for t in spec.targets]
    else:
        runs = [{**t.overrides, **truth, "indenter_center": tuple(c)} for t in spec.targets
                for c in reference.impact_centers(2 * k)[k:]]
    fwd = reference.sized_for(runs)
    out = fwd.check(fwd.map({key: jnp.asarray([r[key] for r in runs]) for key in runs[0]}))
    radii = np.asarray(out.perforation_radius).reshape(len(spec.targets), k).mean(axis=1)
    work = np.asarray(out.energy_history, np.float64).reshape(len(spec.targets), k, -1).mean(axis=1)
    targets = []
    for t, r, w in zip(spec.targets, radii, work):
        extra = _history(w, history_every, history_end) if history_every else {}
        # the file's own radius sigma, if it gives one (a centred file's: the radius's scatter about its trend)
        targets.append(Target(t.overrides, perforation_radius=float(r), label=t.label,
                              radius_sigma=t.radius_sigma, **extra))
    return targets


def _history(work: np.ndarray, every: int, end: int | None) -> dict:
    """The absorbed-energy history fields of a twin target from its work at every step: every ``every``-th
    step up to ``end``, cut after the last window doing at least ``HISTORY_SHARE`` of the final work."""
    steps = np.arange(every, min(len(work), end or len(work)) + 1, every)
    per = np.diff(np.concatenate([[0.0], work[steps - 1]]))
    keep = np.flatnonzero(per >= HISTORY_SHARE * work[-1])
    steps = steps[:keep[-1] + 1] if len(keep) else steps[:1]
    return {"absorbed_energy_history": work[steps - 1].tolist(), "history_steps": steps.tolist()}
