"""The information floor of an impact-point ensemble: how precisely K sub-lattice impact points pin s00 and alpha.

`studies/noise-floor/noise_floor.py` measured that three centred radii pin s00 to about 6 % and alpha to about
0.09: the centred radius is a trend plus a rough part that jumps with every 1 % of s00.  This measures
what the ensemble of `pdjax.impact_points` buys.  The sharp model (LAMMPS semantics, float64,
plate-impact, the scene's 800 steps: the holes the residuals read by default) runs
- at the truth (s00 0.00627, alpha 0.25), every speed, centred and at the first 16 offsets (8 at the
  speeds outside 200, 300, 400 m/s): the scatter of one member across the cell, s (mm), and the
  centred radius against the offsets' mean;
- at s00 x 0.95 and x 1.05 (alpha 0.25) and alpha 0.21 and 0.29 (s00 0.00627), every speed, centred and
  at the first 4 offsets: the slopes of the trend, B = dr/d(ln s00, alpha), from the 4-member means
  (and from the centred runs alone), and the centred radius's roughness about its own plane.
The floor of K offset members is the Gauss-Newton covariance (B^T W B)^-1 with W = K / s^2 per speed
(members as independent draws; checked against the scatter of the 4-member means about their plane),
that of the centred radius has its roughness about its own plane in place of s / sqrt(K) (and the
trend's slopes: its own, over +-5 %, are those of a rough function).  Both for three
speeds (200, 300, 400 m/s) and six (200 ... 400 in steps of 40), with the CPU time each costs.

    python studies/impact-point-ensemble/ensemble_floor.py                  # 227 runs of 800 steps, ~65 min here
    python studies/impact-point-ensemble/ensemble_floor.py --analyse        # only the tables, from the saved runs
    python studies/impact-point-ensemble/ensemble_floor.py --speeds 200 300 400   # only the three speeds (111 runs)
    python studies/impact-point-ensemble/ensemble_floor.py --speeds 200 300 400 --steps 400 \\
        --set target.radius=0.006 --set clamp.0.radius=0.005 \\
        --out studies/impact-point-ensemble/ensemble_floor_reduced.json          # the tests' reduced plate

Besides the radius every run records the other observables of item 3 (`other_observables`): the
back-face deflection, ejected fraction, mean damage, damaged-zone radius, absorbed energy and the
reaction-force history (the indenter's work after every checkpointed chunk, windowed where it is done).

Runs are saved after each batch to ``--out`` (default ensemble_floor.json next to this script) and skipped when
found there, so an interrupted measurement goes on where it stopped; a saved run that lacks an
observable recorded since is redone (it must give the same radii) and keeps its first timing.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import pdjax
from pdjax import metrics
from pdjax.forward import make_forward
from pdjax.smooth_metrics import Temperatures

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

SPEEDS = (200.0, 240.0, 280.0, 300.0, 320.0, 360.0, 400.0)
SETS = {"3 speeds": (200.0, 300.0, 400.0), "6 speeds": (200.0, 240.0, 280.0, 320.0, 360.0, 400.0)}
MEMBERS_TRUTH, MEMBERS_SIDE = 16, 4
KS = (1, 4, 8, 16)


def set_point(s00: float, alpha: float) -> None:
    """Where the floor is measured (S00, ALPHA; --point), and its four side points (SIDE)."""
    global S00, ALPHA, SIDE
    S00, ALPHA = s00, alpha
    SIDE = ((S00 * 0.95, ALPHA), (S00 * 1.05, ALPHA), (S00, ALPHA - 0.04), (S00, ALPHA + 0.04))


set_point(0.00627, 0.25)  # the twin's truth


def key(s00, alpha, speed) -> str:
    return f"{s00:.6g},{alpha:.6g},{speed:g}"


def measure(path: Path, speeds, steps: int | None, overrides=()) -> dict:
    data = json.loads(path.read_text()) if path.exists() else {"runs": {}, "set": list(overrides)}
    if data.get("set", []) != list(overrides):
        raise SystemExit(f"{path}: measured with --set {data.get('set', [])}, not {list(overrides)}; "
                         "give another --out")
    if data.setdefault("point", [S00, ALPHA]) != [S00, ALPHA]:
        raise SystemExit(f"{path}: measured at --point {data['point']}, not {[S00, ALPHA]}; give another --out")
    sim = pdjax.setup(pdjax.load_scene("plate-impact", ["material.alpha=0.25", *overrides]))
    fwd = make_forward(sim, steps=steps, damage="sharp", temperatures=Temperatures(0.0, 0.0, 0.0))
    data["steps"], data["nodes"] = fwd.steps, sim.n_nodes
    center = np.asarray(fwd.params.indenter_center)
    first = [v for v in speeds if v in SETS["3 speeds"]]  # so that a partial measurement answers for three speeds
    todo = [(S00, ALPHA, v, MEMBERS_TRUTH if v in first else MEMBERS_TRUTH // 2) if p is None else (*p, v, MEMBERS_SIDE)
            for group in (first, [v for v in speeds if v not in first]) for p in (None, *SIDE) for v in group]
    # runs saved before all of the other observables were recorded are redone last
    todo = ([t for t in todo if key(*t[:3]) not in data["runs"]]
            + [t for t in todo if key(*t[:3]) in data["runs"] and not recorded(data["runs"][key(*t[:3])])])
    if not todo:
        return data
    fwd = fwd.sized_for([{"speed": v, "s00": S00, "alpha": ALPHA} for v in (min(speeds), max(speeds))], margin=2.0)
    run = jax.jit(lambda f, b, th: f.map(b, th, vectorize=False))
    compiled = set()
    for s00, alpha, speed, k in todo:
        cs = np.concatenate([center[None, :], fwd.impact_centers(k)])
        batch = {"speed": jnp.full(len(cs), speed), "indenter_center": jnp.asarray(cs)}
        theta = {"s00": s00, "alpha": alpha}
        t0 = time.perf_counter()
        out = run(fwd, batch, theta)
        if bool(np.any(np.asarray(out.overflow))):
            fwd = fwd.sized_for([{"speed": speed, "s00": s00, "alpha": alpha, "indenter_center": c} for c in cs[:2]],
                                margin=2.0, again=True)
            t0 = time.perf_counter()
            out = run(fwd, batch, theta)
        fwd.check(out)
        r = np.asarray(out.perforation_radius, np.float64)
        wall = time.perf_counter() - t0
        old = data["runs"].get(key(s00, alpha, speed))
        if old is not None:  # redone for observables recorded since: the same runs, so the same radii
            if [old["centred"], *old["offsets"]] != [float(x) for x in r]:
                raise SystemExit(f"{key(s00, alpha, speed)}: the radii differ from the saved run's; the model changed")
            wall, first = old["wall_s"], old["compiled"]  # the timing of the first measurement stays
        else:
            first = len(cs) not in compiled
        data["runs"][key(s00, alpha, speed)] = {"centred": float(r[0]), "offsets": [float(x) for x in r[1:]],
                                                "wall_s": wall, "members": len(cs), "compiled": first,
                                                "other": other_observables(fwd, out)}
        compiled.add(len(cs))
        path.write_text(json.dumps(data, indent=1))
        print(f"s00 {s00:.6g} alpha {alpha:g} {speed:g} m/s: centred {1e3 * r[0]:.3f} mm, offsets "
              f"{' '.join(f'{1e3 * x:.3f}' for x in r[1:])} ({wall:.1f} s for {len(cs)} runs)", flush=True)
    return data


def recorded(run) -> bool:
    return "other" in run and all(o in run["other"] for o in OBSERVABLES[1:] + ("work_history",))


def other_observables(fwd, out) -> dict:
    """Per run, for item 3 of issue 11: back-face deflection (m), ejected fraction
    (`pdjax.metrics.ejected_fraction`), mean damage, the damaged zone's radius sqrt(n a^2 / pi)
    over the n lattice columns holding a node with damage >= 1/2 (m), the absorbed energy (J, the
    indenter's work) and the reaction-force history: the indenter's work after every checkpointed
    chunk (J, ``work_history``, at the steps ``history_steps``), whose differences are the reaction
    force's impulse per chunk times the speed.  `work_windows` cuts it where the work is done."""
    x0, spacing, thickness, axis = fwd.geometry
    # the history at the ends of the forward's chunks (28 steps at 800), the resolution the saved runs have
    steps = np.unique(np.append(np.arange(fwd.chunk, fwd.steps + 1, fwd.chunk), fwd.steps))
    u = np.asarray(out.u, np.float64)
    dmg = np.asarray(out.damage, np.float64)
    col = metrics.column_index(x0, spacing, axis)
    zone = [np.sqrt(np.unique(col[d >= 0.5 - metrics.DAMAGE_ROUNDOFF]).size * spacing ** 2 / np.pi) for d in dmg]
    return {"back_face_deflection": np.asarray(out.back_face_deflection, np.float64).tolist(),
            "ejected_fraction": [metrics.ejected_fraction(x0, x0 + ui.T, thickness, axis) for ui in u],
            "mean_damage": np.mean(dmg, axis=1).tolist(), "damaged_zone_radius": [float(z) for z in zone],
            "absorbed_energy": np.asarray(out.absorbed_energy, np.float64).tolist(),
            "work_history": np.asarray(out.energy_history, np.float64)[:, steps - 1].tolist(),
            "history_steps": steps.tolist()}


def work_windows(truth) -> tuple[np.ndarray, list[int]]:
    """The history's windows at one speed: the checkpointed chunks in which the members' mean work at the
    truth is at least 1 % of its final value.  The plate is perforated early: at 200-400 m/s all the work
    is done by step 84-140 of 800, in 3-5 chunks of 28 steps, so quarters of the run, or even of the
    first 200 steps, would leave windows empty (their noise covariance singular).  Returns the chunks'
    end indices into ``history_steps`` (the same windows serve every point at that speed, as a target's
    would be fixed) and the steps that bound them."""
    hist = np.asarray(truth["other"]["work_history"], np.float64)[1:]
    steps = np.asarray(truth["other"]["history_steps"])
    per = np.diff(np.concatenate([np.zeros((len(hist), 1)), hist], axis=1), axis=1).mean(axis=0)
    idx = np.flatnonzero(per >= 0.01 * hist.mean(axis=0)[-1])[:MAX_WINDOWS]
    return idx, [int(steps[idx[0] - 1]) if idx[0] > 0 else 0] + steps[idx].tolist()


def plane(pts, r):
    """Least-squares plane r = c + b_s ln(s00 / S00) + b_a (alpha - ALPHA) per column of r [P, S]:
    slopes [S, 2] and the scatter about the plane [S] (None with no degrees of freedom left)."""
    pts = np.asarray(pts)
    X = np.c_[np.ones(len(pts)), np.log(pts[:, 0] / S00), pts[:, 1] - ALPHA]
    coef, *_ = np.linalg.lstsq(X, r, rcond=None)
    e = r - X @ coef
    dof = len(pts) - 3
    return coef[1:].T, (np.sqrt(np.sum(e ** 2, axis=0) / dof) if dof > 0 else None)


def floor_of(B, sigma):
    """1-sigma (s00 relative, alpha) of the Gauss-Newton covariance of radii with slopes B, sigmas."""
    W = B / np.asarray(sigma)[:, None]
    cov = np.linalg.inv(W.T @ W)
    return float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))


def analyse(data: dict, speeds) -> None:
    runs = data["runs"]
    speeds = [v for v in speeds if all(key(s, a, v) in runs for s, a in ((S00, ALPHA),) + SIDE)]
    if not speeds:
        print("no speed has all five points yet")
        return
    truth = [runs[key(S00, ALPHA, v)] for v in speeds]
    pts = [(S00, ALPHA)] + list(SIDE)
    print(f"plate-impact ({data['nodes']} nodes), sharp model, float64, {data['steps']} steps; radii in mm")
    print("\n| speed | centred | offsets: mean | sd of one member | centred - mean | mean of 4 at the 4 side points |")
    print("|---|---|---|---|---|---|")
    s_member = {}
    for v, t in zip(speeds, truth):
        o = np.asarray(t["offsets"])
        s_member[v] = float(np.std(o, ddof=1))
        side = " / ".join(f"{1e3 * np.mean(runs[key(s, a, v)]['offsets'][:MEMBERS_SIDE]):.3f}" for s, a in SIDE)
        print(f"| {v:g} m/s | {1e3 * t['centred']:.3f} | {1e3 * o.mean():.3f} | {1e3 * s_member[v]:.3f} | "
              f"{1e3 * (t['centred'] - o.mean()):+.3f} | {side} |")
    mean4 = np.array([[np.mean(runs[key(s, a, v)]["offsets"][:MEMBERS_SIDE]) for v in speeds] for s, a in pts])
    cent = np.array([[runs[key(s, a, v)]["centred"] for v in speeds] for s, a in pts])
    B4, sc4 = plane(pts, mean4)
    Bc, scc = plane(pts, cent)
    print("\n| speed | dr/d ln s00 (4-mean, centred) | dr/d alpha (4-mean, centred) | 4-mean about its plane | "
          "s / 2 | centred about its plane |")
    print("|---|---|---|---|---|---|")
    for i, v in enumerate(speeds):
        print(f"| {v:g} m/s | {1e3 * B4[i, 0]:+.2f}, {1e3 * Bc[i, 0]:+.2f} | {1e3 * B4[i, 1]:+.2f}, {1e3 * Bc[i, 1]:+.2f} | "
              f"{1e3 * sc4[i]:.3f} | {1e3 * s_member[v] / 2:.3f} | {1e3 * scc[i]:.3f} |")
    pooled_4 = float(np.sqrt(np.mean(sc4 ** 2)))
    pooled_s = float(np.sqrt(np.mean([s_member[v] ** 2 for v in speeds])))
    pooled_c = float(np.sqrt(np.mean(scc ** 2)))
    print(f"\npooled over speeds: one member's sd s = {1e3 * pooled_s:.3f} mm (s / 2 = {1e3 * pooled_s / 2:.3f}); "
          f"4-mean about its plane {1e3 * pooled_4:.3f} mm; centred about its plane {1e3 * pooled_c:.3f} mm")
    per_run = np.mean([r["wall_s"] / r["members"] for r in runs.values() if not r["compiled"]] or
                      [r["wall_s"] / r["members"] for r in runs.values()])
    print(f"one run of {data['steps']} steps: {per_run:.1f} s wall on this machine (2 cores)")
    print("\n| ensemble | speeds | s00 (1 sigma) | alpha (1 sigma) | runs per evaluation | CPU s per evaluation | "
          "1 / (var(s00) x CPU s) |")
    print("|---|---|---|---|---|---|---|")
    for name, vs in SETS.items():
        idx = [speeds.index(v) for v in vs if v in speeds]
        if len(idx) < len(vs):
            continue
        # the centred radius's own slopes over +-5 % are those of a rough function (their signs flip from
        # speed to speed), which a Gauss-Newton floor would read as information: its floor takes the
        # trend's slopes (the offsets' means) and its own scatter about its plane
        rows = [("centred, K = 1", 1, B4[idx], [scc[i] for i in idx])]
        rows += [(f"offsets, K = {k}", k, B4[idx], [s_member[speeds[i]] / np.sqrt(k) for i in idx]) for k in KS]
        for label, k, B, sig in rows:
            fs, fa = floor_of(B, sig)
            cpu = 2 * per_run * k * len(vs)
            print(f"| {label} | {len(vs)} | {100 * fs:.1f} % | {fa:.3f} | {k * len(vs)} | {cpu:.0f} | "
                  f"{1.0 / (fs ** 2 * cpu):.3g} |")


OBSERVABLES = ("perforation_radius", "back_face_deflection", "ejected_fraction", "mean_damage", "damaged_zone_radius",
               "absorbed_energy")
MAX_WINDOWS = 8  # the reaction-force history: the work done in each chunk that does work (`work_windows`)
HISTORY = tuple(f"work in window {j + 1}" for j in range(MAX_WINDOWS))


def _values(run, name, members, cuts=None):
    """[members] values of observable ``name`` at the offsets of one saved batch (None if not recorded);
    the history's windows end at the indices ``cuts`` (`work_windows`)."""
    if name == "perforation_radius":
        return np.asarray(run["offsets"][:members])
    if name in HISTORY:
        h = run.get("other", {}).get("work_history")
        if h is None or cuts is None:
            return None
        j = HISTORY.index(name)
        if j >= len(cuts):
            return None
        h = np.asarray(h, np.float64)[1:1 + members]
        w = np.diff(np.concatenate([np.zeros((len(h), 1)), h], axis=1), axis=1)
        return w[:, cuts[j]]
    if name not in run.get("other", {}):
        return None
    return np.asarray(run["other"][name][1:1 + members])


def analyse_observables(data: dict, speeds) -> None:
    """What the other observables add: the joint floor of K = 4 offset members with each observable's
    noise covariance across the members at the truth (observables share the members, so their
    scatters are correlated) and the slopes of the 4-member means over the five points.  Each table
    has the observables recorded at all of its speeds (runs measured before one was recorded lack it)."""
    runs, pts = data["runs"], [(S00, ALPHA)] + list(SIDE)
    names = OBSERVABLES + HISTORY
    speeds = [v for v in speeds if all(key(s, a, v) in runs for s, a in pts)]
    cuts = {v: work_windows(runs[key(S00, ALPHA, v)]) if "work_history" in runs[key(S00, ALPHA, v)].get("other", {})
            else (None, None) for v in speeds}
    have = {v: [o for o in names if all(_values(runs[key(s, a, v)], o, 1, cuts[v][0]) is not None for s, a in pts)]
            for v in speeds}
    have = {v: obs for v, obs in have.items() if len(obs) > 1}
    if not have:
        print("\nno speed has the other observables at all five points yet")
        return
    B, S, n = {}, {}, {}
    X = np.c_[np.ones(len(pts)), np.log(np.array(pts)[:, 0] / S00), np.array(pts)[:, 1] - ALPHA]
    V = np.linalg.inv(X.T @ X)[1:, 1:]  # the plane's slope covariance per unit variance of a point
    for v, obs in have.items():
        truth = runs[key(S00, ALPHA, v)]
        M = np.stack([_values(truth, o, truth["members"] - 1, cuts[v][0]) for o in obs], axis=1)
        S[v], n[v] = np.cov(M, rowvar=False), len(M)
        means = np.array([[np.mean(_values(runs[key(s, a, v)], o, MEMBERS_SIDE, cuts[v][0])) for o in obs]
                          for s, a in pts])
        B[v] = plane(pts, means)[0]  # [observables, 2]
    print("\nother observables; per speed: sd of one member, d/d ln s00, d/d alpha (SI units)")
    for v, obs in have.items():
        print(f"  {v:g} m/s: " + "; ".join(f"{o} sd {np.sqrt(S[v][i, i]):.3g}, slopes {B[v][i, 0]:+.3g} {B[v][i, 1]:+.3g}"
                                           for i, o in enumerate(obs)))
    for v in have:
        if cuts[v][1] is not None:
            print(f"  {v:g} m/s: the history's windows: the chunks of steps "
                  + ", ".join(f"{a}-{b}" for a, b in zip(cuts[v][1][:-1], cuts[v][1][1:])))
    history = "reaction-force history (work per chunk)"
    groups = [(o, [o]) for o in OBSERVABLES] + [(history, list(HISTORY))]
    groups += [(f"perforation_radius + {o}", [OBSERVABLES[0], *g]) for o, g in groups[1:]]
    groups.append(("all scalars", list(OBSERVABLES)))
    groups.append(("all scalars + history", list(OBSERVABLES + HISTORY)))
    for name, vs in SETS.items():
        if not all(v in have for v in vs):
            continue
        print(f"\n| observables, {name}, K = 4 offsets | s00, alpha (1 sigma) | without the corrections |\n"
              "|---|---|---|")
        for label, grp in groups:
            # a group is scored where each of its scalars is recorded at every speed (the history's windows
            # are per speed: those that do work there)
            if not all(o in have[v] for v in vs for o in grp if o not in HISTORY):
                continue
            if any(o in HISTORY for o in grp) and not all(any(o in have[v] for o in HISTORY) for v in vs):
                continue
            F, raw, why = 0.0, 0.0, None
            for v in vs:
                ix = [have[v].index(o) for o in grp if o in have[v]]
                f, b, r0, why = _fisher(B[v][ix], S[v][np.ix_(ix, ix)], n[v], V)
                if why:
                    break
                F, raw = F + f - b, raw + r0
            if why:
                print(f"| {label} | {why} | |")
                continue
            cells = []
            for M in (F, raw):
                w, _ = np.linalg.eigh(M)
                if w.min() <= 0:  # the slopes' noise explains the information: say what the diagonal would give
                    alone = [f"{100 / np.sqrt(M[0, 0]):.1f} %" if M[0, 0] > 0 else "-",
                             f"{1 / np.sqrt(M[1, 1]):.3f}" if M[1, 1] > 0 else "-"]
                    cells.append(f"not resolved (each with the other known: {alone[0]}, {alone[1]})")
                    continue
                cov = np.linalg.inv(M)
                cells.append(f"{100 * np.sqrt(cov[0, 0]):.1f} %, {np.sqrt(cov[1, 1]):.3f}")
            print(f"| {label} | " + " | ".join(cells) + " |")


def _fisher(B, S, n: int, V, k: int = MEMBERS_SIDE):
    """One speed's Fisher information of the mean of k members for observables with estimated slopes B
    [p, 2] and noise covariance S [p, p] from n members, its bias and the uncorrected k B^T S^-1 B:
    (F, bias, raw, None), or (0, 0, 0, why) when n members cannot estimate p observables' covariance.  S^-1 is scaled by (n - p - 2) / (n - 1), which
    makes it unbiased (Hartlap et al. 2007: an inverse of an estimated covariance is biased high, the more
    so the more observables).  The slopes come from a plane through means of k members, so they carry noise
    of covariance (S / k) x V (V the plane's slope covariance per unit variance), which adds p V to
    E[k B^T S^-1 B]; F - bias is the unbiased estimate.  Without both, a dozen correlated history
    windows from 16 members claim alpha's floor 3x too small (0.001 against 0.003, full plate)."""
    p = len(B)
    if n - p - 2 <= 0:
        return 0.0, 0.0, 0.0, f"{p} observables: more than {n} members can estimate"
    raw = k * B.T @ np.linalg.inv(S) @ B
    return (n - p - 2) / (n - 1) * raw, p * V, raw, None


def analyse_coverage(data: dict, vs=SETS["3 speeds"], k: int = 4) -> None:
    """Coverage of the reported 2 sigma (item 4), linearised around the truth, from the saved runs.

    The model is what a calibration with impact_points = k fits: the mean of members 1..k, which at
    the truth is its measured value (rough part included) and moves with the slopes of its plane
    through the five points.  Each twin's targets are the mean of k other members at the truth, any
    k of members k+1..16 (the targets' own lattice scatter).  Each twin is fitted as `calibrate`
    does: sigma of every row = the model's pooled standard error (members 1..k) for the measurement
    (the default of an omitted sigma) and again for the model, in quadrature; covariance (J^T W J)^-1
    inflated by chi^2 / dof when that exceeds 1."""
    from itertools import combinations

    runs = data["runs"]
    if not all(key(s, a, v) in runs for v in vs for s, a in [(S00, ALPHA)] + list(SIDE)):
        print("\ncoverage: not every point measured yet")
        return
    pts = [(S00, ALPHA)] + list(SIDE)
    offs = np.array([runs[key(S00, ALPHA, v)]["offsets"] for v in vs])  # [speeds, 16]
    model = offs[:, :k].mean(axis=1)
    B = plane(pts, np.array([[np.mean(runs[key(s, a, v)]["offsets"][:k]) for v in vs] for s, a in pts]))[0]
    se = np.sqrt(np.mean(np.var(offs[:, :k], axis=1, ddof=1)) / k)
    sigma = np.full(len(vs), np.hypot(se, se))
    W = B / sigma[:, None]
    cov0 = np.linalg.inv(W.T @ W)
    pool = list(combinations(range(k, offs.shape[1]), k))
    errs, inside = [], []
    for sub in pool:
        t = offs[:, list(sub)].mean(axis=1)
        d = cov0 @ W.T @ ((t - model) / sigma)  # (ln s00, alpha) of the fit minus the truth
        r = (model + B @ d - t) / sigma
        cov = cov0 * max(1.0, float(r @ r) / max(len(vs) - 2, 1))
        sd = np.sqrt(np.diag(cov))
        errs.append(d)
        inside.append(np.abs(d) <= 2 * sd)
    errs, inside = np.array(errs), np.array(inside)
    disjoint = [i for i, sub in enumerate(pool) if sub in [tuple(range(j, j + k)) for j in range(k, offs.shape[1], k)]]
    print(f"\ncoverage of 2 sigma, {len(vs)} speeds, K = {k} (linearised at the truth; targets: means of {k} of "
          f"members {k + 1}..{offs.shape[1]}, {len(pool)} twins; sigma per row {1e3 * sigma[0]:.4f} mm)")
    print(f"  truth inside 2 sigma: s00 {100 * inside[:, 0].mean():.1f} %, alpha {100 * inside[:, 1].mean():.1f} %, "
          f"both {100 * np.all(inside, axis=1).mean():.1f} %")
    print(f"  error sd over the twins: s00 {100 * errs[:, 0].std():.2f} %, alpha {errs[:, 1].std():.4f}; "
          f"reported 1 sigma before inflation {100 * np.sqrt(cov0[0, 0]):.2f} %, {np.sqrt(cov0[1, 1]):.4f}")
    for i in disjoint:
        print(f"  twin of members {pool[i][0] + 1}-{pool[i][-1] + 1}: s00 {100 * errs[i, 0]:+.2f} %, "
              f"alpha {errs[i, 1]:+.4f}, inside 2 sigma: {bool(np.all(inside[i]))}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("ensemble_floor.json"))
    ap.add_argument("--speeds", type=float, nargs="+", default=list(SPEEDS))
    ap.add_argument("--steps", type=int, default=None, help="default: the scene's run.steps (800)")
    ap.add_argument("--set", action="append", default=[], help="scene override (another plate: another --out)")
    ap.add_argument("--analyse", action="store_true", help="no runs: the tables from --out")
    ap.add_argument("--point", type=float, nargs=2, metavar=("S00", "ALPHA"), default=[S00, ALPHA],
                    help="where to measure the floor (default: the twin's truth, 0.00627 0.25)")
    args = ap.parse_args(argv)
    set_point(*args.point)
    if args.analyse and json.loads(args.out.read_text()).get("point", [0.00627, 0.25]) != list(args.point):
        raise SystemExit(f"{args.out} was measured at another --point")
    data = json.loads(args.out.read_text()) if args.analyse else measure(args.out, args.speeds, args.steps, args.set)
    analyse(data, list(args.speeds))
    analyse_observables(data, list(args.speeds))
    analyse_coverage(data)


if __name__ == "__main__":
    main()
