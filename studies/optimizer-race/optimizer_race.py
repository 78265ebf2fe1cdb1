"""Parameter error against wall time: the gradient calibration against two derivative-free baselines,
each from several starting points (issue 11, item 6).

All three minimise the same loss in the same coordinates (log s00, logit alpha): that of a calibration
file, as `pdjax calibrate` builds it (sharp-model residuals at the end of the run, the mean over the
file's impact points, each sigma the measurement's and the ensemble's standard error at the method's
start, `inverse.Objective`):
- **Levenberg-Marquardt**: `inverse.calibrate` with the file's defaults (one smooth-model Jacobian at the
  start, then a trend through the points seen, points ranked by the trend's loss);
- **Nelder-Mead**: scipy.optimize, initial simplex steps of 0.1, one residual-only evaluation per point;
- **differential evolution**: scipy.optimize, population 5 per parameter (10), the start as one member,
  searching the box the starts are drawn from.
The starts are the first N points of a Halton sequence over s00 x [0.7, 1.3] and alpha in [0.1, 0.45]
(the file's [truth] sets the centre; the file's own init is not used).  A method's error at a time is
that of its best point so far (Levenberg-Marquardt: its best-ranked point).  Wall times include
compilation, as a user's run (the persistent compilation cache warm from the first start on).

    python studies/optimizer-race/optimizer_race.py examples/lammps-a-reduced.toml --nm-evals 30 --de-evals 30
                                                     # ~75 min here
    python studies/optimizer-race/optimizer_race.py examples/lammps-a-reduced.toml --methods levenberg-marquardt --keep
                                                     # rerun one method, keep the others' traces in --out
    python studies/optimizer-race/optimizer_race.py examples/twin.toml --twin-targets --set target.radius=0.006 \\
        --set clamp.0.radius=0.005 --starts 5                     # reduced plate, targets made there
    python studies/optimizer-race/optimizer_race.py examples/twin.toml --analyse race.json   # table and plot again

Levenberg-Marquardt runs up to the file's optimizer.max_iter (20 by default) and stops when it says it
has converged; the baselines run a fixed number of evaluations (``--nm-evals``, ``--de-evals``).

``--twin-targets`` replaces the file's radii by the sharp model's at [truth], each the mean over impact
points K+1..2K (the model's own ensemble uses 1..K), as examples/twin.toml was made
(`inverse.twin.twin_targets`).  Prints the table of median and range over the starts at a few wall
times, the time each method first reaches s00 within 3 % and alpha within 0.03 (the issue's goal), and
saves the traces (JSON) and a plot.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from scipy import optimize

import inverse
import pdjax
from inverse import build_models, transforms
from inverse.spec import load_spec
from inverse.twin import twin_targets
from pdjax.impact_points import halton

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

GOAL = (3.0, 0.03)  # s00 error %, alpha error: the goal
BOX = {"s00": (0.7, 1.3), "alpha": (0.1, 0.45)}  # s00 as factors of the truth, alpha absolute


class Budget(Exception):
    """The evaluation budget is spent (a hard limit, also inside a simplex shrink or a DE generation)."""


def starts(truth: dict, n: int) -> list[dict]:
    u = np.array([[halton(i, 2), halton(i, 3)] for i in range(2, n + 2)])  # from 2: index 1 is the box centre
    s00 = truth["s00"] * (BOX["s00"][0] + u[:, 0] * (BOX["s00"][1] - BOX["s00"][0]))
    alpha = BOX["alpha"][0] + u[:, 1] * (BOX["alpha"][1] - BOX["alpha"][0])
    return [{"s00": float(a), "alpha": float(b)} for a, b in zip(s00, alpha)]


def errors(theta: dict, truth: dict) -> tuple[float, float]:
    return 100 * abs(theta["s00"] / truth["s00"] - 1), abs(theta["alpha"] - truth["alpha"])


def run_gradient(spec, fwd, ref, targets, init, max_iter):
    t0 = time.perf_counter()
    trace = []

    def seen(h):
        trace.append((time.perf_counter() - t0, h.loss, *errors(h.best_params, spec.truth)))

    # `inverse.fit` of the file (every field of it) from ``init`` on these models and targets
    res = inverse.fit(dataclasses.replace(spec, init=dict(init)), models=inverse.Models(fwd, ref), targets=targets,
                      max_iter=max_iter, callback=seen)
    return trace, {"params": res.params, "stderr": res.stderr, "reason": res.reason, "wall_s": res.wall_s}


def run_baseline(method, spec, ref, targets, init, budget, seed):
    names = sorted(init)
    bnd = transforms.bounds_for(names, spec.bounds or None)
    t0 = time.perf_counter()
    obj = inverse.Objective(ref, targets, names, bnd, impact_points=spec.impact_points)
    obj.resize(init)  # as calibrate sizes its contact lists at the start
    to_z = lambda th: np.array([float(transforms.to_unconstrained(th, bnd)[n]) for n in names])
    phys = lambda x: {n: float(v) for n, v in transforms.to_physical(dict(zip(names, map(jnp.asarray, x))),
                                                                      bnd).items()}
    z0 = to_z(init)
    trace, best = [], [math.inf, None]

    def loss(x):
        if len(trace) >= budget:
            raise Budget
        z = dict(zip(names, map(jnp.asarray, np.asarray(x, float))))
        ev = obj.evaluate(z, jacobian=False)
        if bool(ev.overflow):  # as calibrate does: a larger contact list, the same point again
            obj.resize(phys(x), again=True)
            ev = obj.evaluate(z, jacobian=False)
        r = np.asarray(ev.residuals)
        if not trace and obj.k > 1:  # the first point is the start (both methods): the sigmas from there, as calibrate
            before = obj.sigmas
            obj.set_model_scatter(ev.members)
            r = r * before / obj.sigmas
        v = 0.5 * float(r @ r) if bool(ev.finite) and np.all(np.isfinite(r)) else math.inf
        if v < best[0]:
            best[:] = [v, phys(x)]
        trace.append((time.perf_counter() - t0, v, *errors(best[1], spec.truth)))
        return v

    try:
        if method == "nelder-mead":
            simplex = np.vstack([z0, z0 + 0.1 * np.eye(len(names))])
            optimize.minimize(loss, z0, method="Nelder-Mead",
                              options={"initial_simplex": simplex, "maxfev": budget, "xatol": 1e-4, "fatol": 1e-6})
        else:
            lo = {"s00": spec.truth["s00"] * BOX["s00"][0], "alpha": BOX["alpha"][0]}
            hi = {"s00": spec.truth["s00"] * BOX["s00"][1], "alpha": BOX["alpha"][1]}
            box = list(zip(to_z(lo), to_z(hi)))
            optimize.differential_evolution(loss, box, x0=np.clip(z0, *np.array(box).T), seed=seed, popsize=5,
                                            maxiter=10_000, polish=False, tol=0.0, init="halton")
    except Budget:
        pass
    return trace, {"params": best[1]}


def at(trace, t):
    """(s00 error, alpha error) of the best point by wall time t (nan before the first evaluation)."""
    rows = [r for r in trace if r[0] <= t]
    return (rows[-1][2], rows[-1][3]) if rows else (math.nan, math.nan)


def reach(trace):
    for t, _, es, ea in trace:
        if es <= GOAL[0] and ea <= GOAL[1]:
            return t
    return math.inf


def reach_loss(trace, level: float = 1.0):
    """Wall time of the first evaluation whose loss is <= level (1: every radius within about one sigma)."""
    return next((t for t, v, *_ in trace if v <= level), math.inf)


def _why(reason: str) -> str:
    return "converged" if reason.startswith("the trend's") else reason


def _median(ts):
    """Median of times with misses as inf, and the range of the hits ("-" with none)."""
    ts = np.asarray(ts, float)
    ok = np.isfinite(ts)
    rng = f"{ts[ok].min():.0f}-{ts[ok].max():.0f}" if ok.any() else "-"
    return f"{np.median(ts):.0f} ({rng}), {ok.sum()}/{len(ts)}"


def analyse(data, plot):
    methods = list(data["runs"])
    tmax = max(r[0] for m in methods for tr in data["runs"][m] for r in tr["trace"])
    grid = [t for t in (60, 120, 300, 600, 1200, 2400, 4800) if t <= 1.2 * tmax] or [tmax]
    print(f"{data['file']}{' (twin targets made on this plate)' if data['twin_targets'] else ''}: "
          f"{len(data['starts'])} starts; truth {data['truth']}; float64, this machine")
    print("| method | evaluations per start | time to s00 < 3 % and alpha < 0.03: median (range), reached | "
          "time to a loss <= 1: median (range), reached | "
          + " | ".join(f"error at {t:g} s: s00 %, alpha (median)" for t in grid) + " |")
    print("|---" * (4 + len(grid)) + "|")
    for m in methods:
        runs = data["runs"][m]
        cells = []
        for t in grid:
            e = np.array([at(r["trace"], t) for r in runs])
            cells.append(f"{np.nanmedian(e[:, 0]):.2f}, {np.nanmedian(e[:, 1]):.4f}" if np.isfinite(e).any() else "-")
        ev = [len(r["trace"]) for r in runs]
        print(f"| {m} | {min(ev)}-{max(ev)} | {_median([reach(r['trace']) for r in runs])} | "
              f"{_median([reach_loss(r['trace']) for r in runs])} | " + " | ".join(cells) + " |")
    print("\n| method | start | evaluations | wall s | s00 error, alpha error at the end | lowest loss | end |")
    print("|---|---|---|---|---|---|---|")
    for m in methods:
        for i, r in enumerate(data["runs"][m]):
            tr = r["trace"]
            sd = r["end"].get("stderr")
            band = ""
            if sd:
                truth = data["truth"]
                zs = abs(r["end"]["params"]["s00"] - truth["s00"]) / sd["s00"]
                za = abs(r["end"]["params"]["alpha"] - truth["alpha"]) / sd["alpha"]
                band = f"; {zs:.1f} and {za:.1f} reported sigmas"
            print(f"| {m} | {i} | {len(tr)} | {tr[-1][0]:.0f} | {tr[-1][2]:.2f} %, {tr[-1][3]:.4f}{band} | "
                  f"{min(v for _, v, *_ in tr):.3g} | {_why(r['end'].get('reason', 'budget'))} |")
    if plot:
        _plot(data, plot)
        print(f"plot: {plot}")


def _plot(data, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401

    warnings.filterwarnings("ignore", "All-NaN slice", RuntimeWarning)  # times before a start's first evaluation
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    tmax = max(r[0] for m in data["runs"] for tr in data["runs"][m] for r in tr["trace"])
    ts = np.geomspace(5.0, tmax, 80)
    for k, (m, runs) in enumerate(data["runs"].items()):
        e = np.array([[at(r["trace"], t) for t in ts] for r in runs])  # [starts, times, 2]
        for ax, j in zip(axes, (0, 1)):
            ax.plot(ts, np.nanmedian(e[:, :, j], axis=0), color=f"C{k}", label=f"{m} (median)")
            ax.fill_between(ts, np.nanmin(e[:, :, j], axis=0), np.nanmax(e[:, :, j], axis=0), color=f"C{k}", alpha=0.2)
    for ax, g, name in zip(axes, GOAL, ("s00 error (%)", "alpha error")):
        ax.axhline(g, color="k", ls="--", lw=1)
        ax.set(xscale="log", yscale="log", xlabel="wall time (s)", ylabel=name)
        ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{Path(data['file']).name}: best point so far, median and range over {len(data['starts'])} starts",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", help="calibration file (TOML) with a [truth] table")
    ap.add_argument("--set", action="append", default=[], help="scene override, as pdjax calibrate --set")
    ap.add_argument("--starts", type=int, default=5)
    ap.add_argument("--twin-targets", action="store_true", help="targets from the sharp model at [truth] (see above)")
    ap.add_argument("--lm-iter", type=int, default=None, help="Levenberg-Marquardt iterations (default: the file's "
                    "optimizer.max_iter, 20 unless set)")
    ap.add_argument("--nm-evals", type=int, default=30, help="Nelder-Mead evaluations")
    ap.add_argument("--de-evals", type=int, default=40, help="differential evolution evaluations")
    ap.add_argument("--methods", default="levenberg-marquardt,nelder-mead,differential-evolution")
    ap.add_argument("--out", default="optimizer_race.json")
    ap.add_argument("--plot", default="optimizer_race.png")
    ap.add_argument("--analyse", default=None, help="print the table and plot of a saved JSON, run nothing")
    ap.add_argument("--keep", action="store_true", help="keep the runs of the other methods saved in --out "
                    "(rerun only --methods)")
    args = ap.parse_args(argv)
    if args.analyse:
        analyse(json.loads(Path(args.analyse).read_text()), args.plot)
        return
    spec = load_spec(args.file, args.set)
    if set(spec.truth) != {"s00", "alpha"}:
        raise SystemExit(f"{args.file}: needs a [truth] table with s00 and alpha (the error is measured against it)")
    fwd, ref = build_models(spec)
    if ref is None:
        raise SystemExit(f"{args.file}: residuals = 'smooth': the baselines here run the sharp model")
    t0 = time.perf_counter()
    targets = twin_targets(spec, ref) if args.twin_targets else spec.targets
    print("targets: " + ", ".join(f"{t.describe()} {t.perforation_radius * 1e3:.5f} mm" for t in targets)
          + (f" (made in {time.perf_counter() - t0:.1f} s)" if args.twin_targets else ""), flush=True)
    data = {"file": args.file, "set": args.set, "twin_targets": args.twin_targets, "truth": spec.truth,
            "targets": [t.perforation_radius for t in targets], "starts": starts(spec.truth, args.starts),
            "runs": {}}
    if args.keep and Path(args.out).exists():
        old = json.loads(Path(args.out).read_text())
        if (old["targets"], old["starts"]) != (data["targets"], data["starts"]):
            raise SystemExit(f"{args.out}: other targets or starts than this run's; --keep needs the same")
        data["runs"] = {m: r for m, r in old["runs"].items() if m not in args.methods.split(",")}
    lm_iter = spec.optimizer["max_iter"] if args.lm_iter is None else args.lm_iter
    for m in args.methods.split(","):
        data["runs"][m] = []
        for i, init in enumerate(data["starts"]):
            if m == "levenberg-marquardt":
                trace, end = run_gradient(spec, fwd, ref, targets, init, lm_iter)
            else:
                trace, end = run_baseline(m, spec, ref, targets, init,
                                          args.nm_evals if m == "nelder-mead" else args.de_evals, seed=i)
            data["runs"][m].append({"start": init, "trace": trace, "end": end})
            es, ea = trace[-1][2:]
            print(f"{m} start {i} {init}: {len(trace)} evaluations, {trace[-1][0]:.1f} s, best: s00 error {es:.2f} %, "
                  f"alpha error {ea:.4f}; goal reached at {reach(trace):.1f} s", flush=True)
            Path(args.out).write_text(json.dumps(data, indent=1, default=float))
    analyse(data, args.plot)
    print(f"traces: {args.out}")


if __name__ == "__main__":
    main()
