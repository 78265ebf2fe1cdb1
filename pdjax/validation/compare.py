"""Run one LAMMPS PERI input script in pdjax and in LAMMPS and compare the two, quantity by quantity.

This is the measuring half of the pdjax-vs-LAMMPS cross-validation: ``pdjax.validation.report``
prints the table (rows from :mod:`pdjax.validation.tables`), ``tests/test_cross_lammps.py`` asserts it.
Everything is float64.

Runs
----
:func:`run_pdjax` reads the script with :func:`pdjax.lammps.load_lammps_script`, discretises it
with :func:`pdjax.setup`, starts from :func:`pdjax.integrator.initial_state` (LAMMPS's ``run 0``
set-up force call) and advances it with :func:`pdjax.integrator.make_chunk` one sample interval at a
time, recording displacements ``u``, velocities ``v``, damage and the LAMMPS thermo ``ke`` and
``press`` of :func:`pdjax.observers.make_observer` at every sample.  :func:`run_lammps_script` runs
the same script with :func:`pdjax.validation.lammps_run.run_lammps`, sampled at the same steps (LAMMPS's
absolute positions become displacements ``x - x(step 0)``).  Both return a :class:`Trajectory`.
Sampling does not change LAMMPS's trajectory on the two validation scenes: 1000 (600) steps sampled
every 10 or every 100 steps give bit-identical velocities, damage and thermo (measured).

Nodes are matched by reference position (:func:`node_keys`: ``round(x0 / a)``, exact for lattice
points); :func:`align` puts a trajectory's nodes into another's order.

Quantities
----------
* :func:`relative_difference`: ``|a - b| / |b|`` (Frobenius norms over all nodes), ``b`` = LAMMPS;
  per sample for ``u`` and ``v`` in :func:`field_differences`.
* :func:`first_break`: the first sampled step with damage > 0 somewhere, the damaged nodes and their
  damage.  LAMMPS exposes no bond (partner) list, so "the same bonds break first, at the same step" is
  checked through the practical proxy "the same nodes are damaged, with the same damage values, at
  the same step": damage is the broken fraction of a node's partner volume, so equal values mean the
  same broken partner volume at every node (for the handful of bonds that break first that pins the
  bonds down unless two different bond sets give identical per-node fractions).
* :func:`thermo_differences`: thermo ``ke`` and ``press`` at the thermo steps.  ``press`` is
  ``(2 ke + W) / (3 V)``, ``V`` the shrink-wrapped box.  LAMMPS resets that box only when it
  re-neighbours, pdjax's observer uses the box of the current positions, so the raw values differ by
  ``V_pdjax / V_lammps`` (up to a few per cent once nodes fly off).  ``press_v`` compares
  ``press * V`` = ``(2 ke + W) / 3``, which both codes define identically; ``volume`` the boxes.
* :func:`damage_histogram` / :func:`histogram_distance`: ``HIST_BINS`` bins on [0, 1] of the damage
  rounded to 1e-9 (equal damage sits on bin edges such as 0.4 and the two codes' sums differ in the
  last bits: measured 1.3e-15; rounding keeps round-off from moving a node across an edge); distance
  = sum of |count differences| / node count (one node changing bin gives 2/N).
* :func:`impact_metrics`: :func:`pdjax.metrics.compute` (perforation radius, ejected fraction, ...)
  of the last sample, with the scene's plate thickness and impact axis.

Tolerances: the round-off spread
--------------------------------
Fracture is chaotic: after bonds break, two correct codes drift apart, so the tolerance of each
full-run quantity is measured, not chosen.  Two LAMMPS runs that differ only at round-off level are
compared with LAMMPS (:func:`compare_runs` on them gives the *spread*), and the tolerance is
``max(K_SPREAD * spread, floor)`` (:func:`tolerance`; floors in :data:`FLOORS`; both in
:mod:`pdjax.validation.tolerances`):

* ``threads``: 1 versus 2 OpenMP threads (``-sf omp``).  Measured: these stay *bit-identical* for
  the first ~300 steps of the LAMMPS example and ~50 of the plate (LAMMPS's per-atom bond sums do
  not depend on the thread count; only the short-range contact sums, reduced across threads, do),
  so this alone under-estimates how round-off grows.
* ``jitter``: every atom displaced by at most ``JITTER`` = 1e-18 m (``displace_atoms random``, about
  one unit in the last place of a 5e-3 m coordinate: the resolution LAMMPS stores positions at).
  This seeds a round-off-sized difference in every bond from step 0, as a different summation order
  (another code) does.

The spread of a quantity is the larger of the two, step by step.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np
from numpy.typing import NDArray

from pdjax.validation.tolerances import (
    EARLY_BOUND,
    FLOORS,
    K_SPREAD,
    column_resolution,
    tolerance,
)

# LAMMPS's OpenMP threads busy-wait by default; on a loaded 2-core machine that makes the 2-thread run
# 5x slower (measured).  The wait policy changes no result; it only works before libgomp is loaded.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__all__ = [
    "Trajectory", "FirstBreak", "Differences", "SceneSpec", "Study", "K_SPREAD", "FLOORS",
    "HIST_BINS", "JITTER", "EARLY_BOUND", "run_pdjax", "run_lammps_script", "node_keys", "match_nodes",
    "align", "relative_difference", "field_differences", "first_break", "same_first_break",
    "thermo_differences", "box_volume", "damage_histogram", "histogram_distance", "impact_metrics",
    "compare_runs", "tolerance", "column_resolution", "steps_until_break",
    "study",
]

#: Damage histogram bins on [0, 1].
HIST_BINS = 10

#: Amplitude (m) of the random displacement of the ``jitter`` spread run.
JITTER = 1e-18



# ==================================================================================================
# trajectories
# ==================================================================================================


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Samples of one run of one code; ``S`` samples (step 0 first), ``N`` nodes.

    Attributes:
        code: e.g. ``"pdjax"``, ``"lammps-1t"``, ``"lammps-2t"``, ``"lammps-1t-jitter"``.
        steps: (S,) step numbers.
        x0: (N, 3) reference positions (step 0).
        u: (S, N, 3) displacements from ``x0``.
        v: (S, N, 3) velocities.
        damage: (S, N) damage (LAMMPS ``compute damage/atom``).
        ke: (S,) thermo ``ke`` (sum over nodes of 0.5 rho v^2).
        press: (S,) thermo ``press``.
        volume: (S,) the box volume in ``press``.
        spacing: lattice spacing a.
        bond_count: (N,) bond ends per node at set-up, or None.
        wall_s: wall time of the run (set-up, compilation and sampling included).
        version: code version.
    """

    code: str
    steps: NDArray[np.int64]
    x0: NDArray[np.float64]
    u: NDArray[np.float64]
    v: NDArray[np.float64]
    damage: NDArray[np.float64]
    ke: NDArray[np.float64]
    press: NDArray[np.float64]
    volume: NDArray[np.float64]
    spacing: float
    bond_count: Optional[NDArray[np.int64]] = None
    wall_s: float = math.nan
    version: str = ""

    @property
    def n_nodes(self) -> int:
        return int(self.x0.shape[0])

    def take(self, order: NDArray[np.intp]) -> "Trajectory":
        """The same trajectory with its nodes in ``order``."""
        return dataclasses.replace(
            self, x0=self.x0[order], u=self.u[:, order], v=self.v[:, order], damage=self.damage[:, order],
            bond_count=None if self.bond_count is None else self.bond_count[order])

    def at(self, step: int) -> int:
        """Sample index of ``step`` (KeyError if it was not sampled)."""
        hit = np.nonzero(self.steps == step)[0]
        if not len(hit):
            raise KeyError(f"step {step} was not sampled by {self.code}")
        return int(hit[0])


def _sample_steps(steps: int, every: int) -> list[int]:
    out = [0]
    while out[-1] < steps:
        out.append(min(out[-1] + every, steps))
    return out


def box_volume(x: NDArray[np.float64], pad: float = 1e-4) -> float:
    """Shrink-wrapped box volume of positions ``x`` [N, 3]: each extent padded by ``pad`` of itself on
    both sides, as LAMMPS (and pdjax's observer) do."""
    ext = x.max(axis=0) - x.min(axis=0)
    return float(np.prod(ext * (1.0 + 2.0 * pad)))


def run_pdjax(script: str | Path, steps: int, sample_every: int, overrides: list[str] | dict | None = None,
              code: str = "pdjax", fine: tuple[int, int] | None = None) -> Trajectory:
    """Run a LAMMPS input script in pdjax for ``steps`` steps, sampled every ``sample_every`` steps
    (and at every step ``lo < s <= hi`` of ``fine = (lo, hi)``, to locate the first break).

    The script's own ``run N`` is replaced by ``steps``.  The steps go through the run core of
    `pdjax run` (`pdjax.runner.Runner`), so the trajectory is that of ``pdjax run`` on the same scene.
    """
    import jax  # noqa: PLC0415 - keep ``import pdjax.validation.compare`` light

    import pdjax  # noqa: PLC0415
    from pdjax.lammps import load_lammps_script  # noqa: PLC0415
    from pdjax.runner import Runner  # noqa: PLC0415

    t0 = time.perf_counter()
    sim = pdjax.setup(load_lammps_script(script, overrides))
    model, params, config = sim.model, sim.params, sim.config
    v0 = getattr(sim, "v0", None)  # initial velocities, when the engine has them
    v0 = None if v0 is None else np.asarray(v0).T
    targets = set(_sample_steps(steps, sample_every))
    if fine is not None:
        targets |= set(range(max(fine[0] + 1, 0), min(fine[1], steps) + 1))
    targets = sorted(targets)
    runner = Runner(model, config, params, v0, n_nodes=sim.n_nodes)
    state = runner.start()
    rec: dict[str, list] = {k: [] for k in ("u", "v", "damage", "ke", "press", "volume")}
    for a, b in zip([None, *targets[:-1]], targets):
        if a is not None:
            state = runner.advance(state, b - a)
        obs = runner.observe(state)
        u = np.asarray(state.u, np.float64).T
        rec["u"].append(u)
        rec["v"].append(np.asarray(state.v, np.float64).T)
        rec["damage"].append(np.asarray(obs["damage"], np.float64))
        rec["ke"].append(float(obs["ke_density"]))
        rec["press"].append(float(obs["pressure"]))
        rec["volume"].append(box_volume(sim.reference_positions + u))
    return Trajectory(
        code=code, steps=np.asarray(targets, np.int64), x0=np.asarray(sim.reference_positions, np.float64),
        u=np.stack(rec["u"]), v=np.stack(rec["v"]), damage=np.stack(rec["damage"]), ke=np.asarray(rec["ke"]),
        press=np.asarray(rec["press"]), volume=np.asarray(rec["volume"]), spacing=float(model.spacing),
        bond_count=np.asarray(model.family.mask).sum(axis=1).astype(np.int64),
        wall_s=time.perf_counter() - t0, version=f"pdjax {pdjax.__version__} (jax {jax.__version__})")


def run_lammps_script(script: str | Path, steps: int, sample_every: int, threads: int = 1,
                      with_bonds: bool = False, jitter: float = 0.0, seed: int = 48271) -> Trajectory:
    """Run a LAMMPS input script in LAMMPS (its final ``run`` replaced by ``steps`` steps), sampled
    every ``sample_every`` steps (:func:`pdjax.validation.lammps_run.run_lammps`).

    ``jitter`` > 0 displaces every atom by a uniform random amount in [-jitter, jitter] per coordinate
    (``displace_atoms all random``, before the bonds are made) for the round-off spread.
    """
    from pdjax.lammps import parse_lammps_script  # noqa: PLC0415
    from pdjax.validation.lammps_run import run_lammps, strip_final_run

    t0 = time.perf_counter()
    text = Path(script).read_text()
    spacing = float(parse_lammps_script(script).lattice.spacing)
    code = f"lammps-{threads}t"
    if jitter > 0:
        text = strip_final_run(text) + f"displace_atoms all random {jitter!r} {jitter!r} {jitter!r} {seed} units box\n"
        code += "-jitter"
    r = run_lammps(text, run_steps=steps, sample_every=sample_every, threads=threads, with_bonds=with_bonds)
    return Trajectory(
        code=code, steps=np.asarray(r.steps, np.int64), x0=r.x0.copy(), u=r.x - r.x0[None], v=np.asarray(r.v),
        damage=np.asarray(r.damage), ke=np.asarray(r.ke), press=np.asarray(r.press), volume=np.asarray(r.volume),
        spacing=spacing, bond_count=r.bond_count, wall_s=time.perf_counter() - t0,
        version=f"LAMMPS {r.lammps_version}")


# ==================================================================================================
# matching and quantities
# ==================================================================================================


def node_keys(x0: NDArray[np.float64], spacing: float) -> NDArray[np.int64]:
    """Integer lattice indices round(x0 / a) [N, 3] of reference positions."""
    return np.rint(np.asarray(x0) / spacing).astype(np.int64)


def match_nodes(x0_ref: NDArray[np.float64], x0_other: NDArray[np.float64], spacing: float) -> NDArray[np.intp]:
    """``order`` such that ``x0_other[order]`` lists the nodes of ``x0_ref`` in its order.

    Raises ValueError when the node sets differ (count or any lattice point) or a reference position
    is more than 1e-6 a from its lattice point.
    """
    ka, kb = node_keys(x0_ref, spacing), node_keys(x0_other, spacing)
    if len(ka) != len(kb):
        raise ValueError(f"node counts differ: {len(ka)} and {len(kb)}")
    for x, k in ((x0_ref, ka), (x0_other, kb)):
        off = float(np.max(np.abs(np.asarray(x) / spacing - k))) if len(k) else 0.0
        if off > 1e-6:
            raise ValueError(f"a reference position is {off:.2e} lattice spacings from its lattice point")
    index = {tuple(k): i for i, k in enumerate(kb.tolist())}
    if len(index) != len(kb):
        raise ValueError("two nodes share a lattice point")
    try:
        return np.array([index[tuple(k)] for k in ka.tolist()], dtype=np.intp)
    except KeyError as e:
        raise ValueError(f"lattice point {e.args[0]} is in one node set only") from None


def align(ref: Trajectory, other: Trajectory) -> Trajectory:
    """``other`` with its nodes in ``ref``'s order (matched by reference position)."""
    return other.take(match_nodes(ref.x0, other.x0, ref.spacing))


def relative_difference(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """|a - b| / |b| in the Frobenius norm (``b`` the reference); NaN when |b| = 0 but a != b."""
    nb = float(np.linalg.norm(b))
    nd = float(np.linalg.norm(np.asarray(a) - np.asarray(b)))
    if nb == 0.0:
        return 0.0 if nd == 0.0 else math.nan
    return nd / nb


def field_differences(a: Trajectory, b: Trajectory) -> dict[int, tuple[float, float]]:
    """{step: (relative difference of u, of v)} at the steps > 0 both sampled (same node order)."""
    out: dict[int, tuple[float, float]] = {}
    for s in a.steps.tolist():
        if s > 0 and s in b.steps:
            i, j = a.at(s), b.at(s)
            out[int(s)] = (relative_difference(a.u[i], b.u[j]), relative_difference(a.v[i], b.v[j]))
    return out


def steps_until_break(t: Trajectory) -> list[int]:
    """Sampled steps > 0 before the first sample at which any node of ``t`` is damaged."""
    out = []
    for k, s in enumerate(t.steps.tolist()):
        if np.any(t.damage[k] > 0):
            break
        if s > 0:
            out.append(int(s))
    return out


@dataclass(frozen=True)
class FirstBreak:
    """The first sampled step with damage > 0 and the damaged nodes there: ``keys`` their lattice
    indices (sorted), ``damage`` their damage in that order; ``step`` -1 when nothing broke."""

    step: int
    keys: NDArray[np.int64]
    damage: NDArray[np.float64]


def first_break(t: Trajectory) -> FirstBreak:
    """:class:`FirstBreak` of a trajectory, at the resolution of its samples."""
    for k, s in enumerate(t.steps.tolist()):
        hit = t.damage[k] > 0
        if np.any(hit):
            keys = node_keys(t.x0[hit], t.spacing)
            order = np.lexsort(keys.T[::-1])
            return FirstBreak(step=int(s), keys=keys[order], damage=t.damage[k][hit][order])
    return FirstBreak(step=-1, keys=np.zeros((0, 3), np.int64), damage=np.zeros(0))


def same_first_break(a: FirstBreak, b: FirstBreak, damage_tol: float = 1e-12) -> bool:
    """Same step, same damaged nodes, damage equal to ``damage_tol``."""
    return (a.step == b.step and a.keys.shape == b.keys.shape and np.array_equal(a.keys, b.keys)
            and bool(np.all(np.abs(a.damage - b.damage) <= damage_tol)))


def _rel(x: float, y: float) -> float:
    return abs(x - y) / abs(y) if y != 0 else (0.0 if x == y else math.inf)


def thermo_differences(a: Trajectory, b: Trajectory, every: int) -> dict[str, dict[int, float]]:
    """Relative differences at the sampled steps > 0 that are multiples of ``every``.

    Keys ``ke``, ``press`` (raw), ``press_v`` (press * box volume), ``volume``; each step -> |a-b|/|b|.
    """
    out: dict[str, dict[int, float]] = {"ke": {}, "press": {}, "press_v": {}, "volume": {}}
    for s in a.steps.tolist():
        if s == 0 or s % every or s not in b.steps:
            continue
        i, j = a.at(s), b.at(s)
        out["ke"][s] = _rel(a.ke[i], b.ke[j])
        out["press"][s] = _rel(a.press[i], b.press[j])
        out["press_v"][s] = _rel(a.press[i] * a.volume[i], b.press[j] * b.volume[j])
        out["volume"][s] = _rel(a.volume[i], b.volume[j])
    return out


def damage_histogram(damage: NDArray[np.float64], bins: int = HIST_BINS) -> NDArray[np.int64]:
    """Node counts in ``bins`` equal bins on [0, 1] of the damage rounded to 1e-9 (0 in the first
    bin, 1 in the last)."""
    h, _ = np.histogram(np.clip(np.round(damage, 9), 0.0, 1.0), bins=bins, range=(0.0, 1.0))
    return h.astype(np.int64)


def histogram_distance(h1: NDArray[np.int64], h2: NDArray[np.int64]) -> float:
    """L1 distance of two histograms over the node count: sum |h1 - h2| / sum h2."""
    return float(np.abs(np.asarray(h1) - np.asarray(h2)).sum() / max(int(np.sum(h2)), 1))


def impact_metrics(t: Trajectory, thickness: float, axis: int = 1, sample: int = -1) -> dict[str, float]:
    """:func:`pdjax.metrics.compute` of one sample (default the last) of a trajectory."""
    from pdjax import metrics  # noqa: PLC0415

    return metrics.compute(t.x0, t.x0 + t.u[sample], t.damage[sample], t.spacing, thickness, axis)


@dataclass
class Differences:
    """Differences of trajectory ``a`` from the reference ``b`` (relative unless said otherwise).

    fields: {step: (u, v)}; thermo: :func:`thermo_differences`; hist_a, hist_b: final damage
    histograms, hist their distance; damage_nodes: nodes whose final damage differs by > 1e-9;
    metrics_a, metrics_b: :func:`impact_metrics`; perforation_radius, ejected_fraction: absolute
    differences (m, fraction); final_u, final_v: field differences at the last sample.
    """

    fields: dict[int, tuple[float, float]]
    thermo: dict[str, dict[int, float]]
    hist_a: NDArray[np.int64]
    hist_b: NDArray[np.int64]
    hist: float
    damage_nodes: int
    metrics_a: dict[str, float]
    metrics_b: dict[str, float]
    perforation_radius: float
    ejected_fraction: float
    final_u: float
    final_v: float


def compare_runs(a: Trajectory, b: Trajectory, *, thickness: float, axis: int = 1,
                 thermo_every: int = 100) -> Differences:
    """Every comparison of ``a`` against the reference ``b`` (nodes matched by position; fields and
    thermo at the steps both sampled; final state at the last step, which must be the same)."""
    b = align(a, b)
    if a.steps[-1] != b.steps[-1]:
        raise ValueError(f"the runs end at different steps: {a.steps[-1]} and {b.steps[-1]}")
    ha, hb = damage_histogram(a.damage[-1]), damage_histogram(b.damage[-1])
    ma, mb = impact_metrics(a, thickness, axis), impact_metrics(b, thickness, axis)
    return Differences(
        fields=field_differences(a, b), thermo=thermo_differences(a, b, thermo_every), hist_a=ha, hist_b=hb,
        hist=histogram_distance(ha, hb), damage_nodes=int(np.sum(np.abs(a.damage[-1] - b.damage[-1]) > 1e-9)),
        metrics_a=ma, metrics_b=mb, perforation_radius=abs(ma["perforation_radius"] - mb["perforation_radius"]),
        ejected_fraction=abs(ma["ejected_fraction"] - mb["ejected_fraction"]),
        final_u=relative_difference(a.u[-1], b.u[-1]), final_v=relative_difference(a.v[-1], b.v[-1]))


# ==================================================================================================
# a scene study: every run and comparison of one input script
# ==================================================================================================


@dataclass(frozen=True)
class SceneSpec:
    """One validation scene: a LAMMPS input script run for ``steps`` steps in both codes, sampled every
    ``sample_every`` steps, thermo compared every ``thermo_every``."""

    name: str
    script: Path
    steps: int
    sample_every: int = 10
    thermo_every: int = 100


@dataclass
class Study:
    """Every run of one scene and their comparisons against ``lammps`` (1 thread).

    ``pdjax_break`` / ``lammps_break``: first breaks at single-step resolution (LAMMPS: a run sampled
    at every step up to its first sample with damage; pdjax: its run is also sampled at every step of
    that last sample interval, or re-run step by step if it breaks elsewhere).
    ``spread``: ``{"threads": Differences, "jitter": Differences}``.
    ``candidates``: {label: (trajectory, Differences)} of the pdjax runs (``"pdjax"``).
    """

    spec: SceneSpec
    thickness: float
    axis: int
    lammps: Trajectory
    lammps2: Trajectory
    jitter: Trajectory
    spread: dict[str, Differences]
    candidates: dict[str, tuple[Trajectory, Differences]]
    pdjax_break: dict[str, FirstBreak]
    lammps_break: FirstBreak

    @property
    def n_nodes(self) -> int:
        return self.lammps.n_nodes

    def spread_of(self, get) -> float:
        """Largest spread of the quantity ``get(Differences)`` over the two spread runs."""
        return max(float(get(d)) for d in self.spread.values())

    def thermo_tolerance(self, key: str, step: int) -> float:
        return tolerance(key, self.spread_of(lambda d: d.thermo[key][step]), n_nodes=self.n_nodes)


def study(spec: SceneSpec, *, log=None) -> Study:
    """Run ``spec`` in pdjax and in LAMMPS (1 thread with bond counts, 2 threads, 1 thread jittered),
    and compare."""
    from pdjax.lammps import load_lammps_script  # noqa: PLC0415

    say = log or (lambda _m: None)
    scene = load_lammps_script(spec.script)
    thickness, axis = float(scene.thickness), int(scene.impact_axis)
    run = lambda **kw: run_lammps_script(spec.script, spec.steps, spec.sample_every, **kw)  # noqa: E731
    lmp1 = run(threads=1, with_bonds=True)
    say(f"{spec.name}: LAMMPS 1 thread {lmp1.wall_s:.1f} s")
    lmp2 = run(threads=2)
    say(f"{spec.name}: LAMMPS 2 threads {lmp2.wall_s:.1f} s")
    jit = run(threads=1, jitter=JITTER)
    say(f"{spec.name}: LAMMPS 1 thread, jittered {jit.wall_s:.1f} s")
    cmp = lambda t: compare_runs(t, lmp1, thickness=thickness, axis=axis, thermo_every=spec.thermo_every)  # noqa: E731
    spread = {"threads": cmp(lmp2), "jitter": cmp(jit)}

    variants: list[tuple[str, Any]] = [("pdjax", contextlib.nullcontext)]
    coarse = first_break(lmp1).step
    lmp_break = first_break(run_lammps_script(spec.script, coarse, 1)) if coarse > 0 else first_break(lmp1)
    window = (coarse - spec.sample_every, coarse) if coarse > 0 else None
    candidates: dict[str, tuple[Trajectory, Differences]] = {}
    breaks: dict[str, FirstBreak] = {}
    for label, ctx in variants:
        with ctx():
            t = run_pdjax(spec.script, spec.steps, spec.sample_every, code=label, fine=window)
            say(f"{spec.name}: {label} {t.wall_s:.1f} s")
            fb = first_break(t)
            if fb.step > 0 and (window is None or not window[0] < fb.step <= window[1]):
                # pdjax broke outside LAMMPS's window: locate its own first break step by step
                fb = first_break(run_pdjax(spec.script, fb.step, 1, code=label))
        breaks[label] = fb
        candidates[label] = (t, cmp(t))
    return Study(spec=spec, thickness=thickness, axis=axis, lammps=lmp1, lammps2=lmp2, jitter=jit, spread=spread,
                 candidates=candidates, pdjax_break=breaks, lammps_break=lmp_break)
