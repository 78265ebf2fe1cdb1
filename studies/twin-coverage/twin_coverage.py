"""Coverage of the reported uncertainty over many twins (issue 11, item 4): is the truth inside 2 sigma
in at least 90 % of them?

Each twin has its own truth, the i-th point of a Halton sequence over s00 x [0.85, 1.15] and alpha in
[0.15, 0.35] around the file's [truth] (s00 as a factor of it, alpha absolute), and its own targets: the
sharp model's radii there, each the mean over impact points K+1..2K (`inverse.twin.twin_targets`: the
model's ensemble uses points 1..K, so the targets carry a lattice scatter of their own, as a measurement
by another code or an experiment would).  Every twin is calibrated as `pdjax calibrate` would calibrate
the file, from the file's own init, with the file's defaults (`inverse.fit`).

A twin is inside when |estimate - truth| <= 2 sigma for s00 and for alpha (each on its own: the marginal
2-sigma interval that a user reads from the report), and "jointly" when the Mahalanobis distance in the
reported covariance is inside the 95 % ellipse (chi^2 with 2 degrees of freedom, 5.99).

    python studies/twin-coverage/twin_coverage.py examples/twin.toml --set target.radius=0.006 \\
        --set clamp.0.radius=0.005 --set run.steps=400 --twins 12     # the reduced plate, ~3 min a twin here
    python studies/twin-coverage/twin_coverage.py --analyse studies/twin-coverage/twin_coverage_reduced.json
    python studies/twin-coverage/twin_coverage.py examples/twin.toml --set target.radius=0.006 \\
        --set clamp.0.radius=0.005 --set run.steps=400 --twins 12 --history-every 28 \\
        --out studies/twin-coverage/twin_coverage_history_reduced.json   # radii and absorbed-energy histories

Twins are saved after each one to ``--out`` and skipped when found there (same file, settings and truth),
so an interrupted measurement goes on where it stopped.  Prints one line per twin and the coverage with a
binomial 95 % interval.  Also saved per twin: every point the calibration evaluated (parameters,
predictions), the rows' sigmas and the smooth Jacobian that was the trend's prior, so that another rule
for the uncertainty can be scored on the same fits (`--analyse`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

import inverse
import pdjax
from inverse import build_models, transforms
from inverse.calibrate import gauss_newton_covariance, map_covariance, probe_covariance
from inverse.optimizers import fit_trend, local_trends
from inverse.spec import load_spec
from inverse.twin import twin_targets
from inverse.uncertainty import ensemble_covariance, posterior_map, wider
from pdjax.impact_points import halton

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

BOX = {"s00": (0.85, 1.15), "alpha": (0.15, 0.35)}
CHI2_2D_95 = 5.991  # the 95 % quantile of chi^2 with 2 degrees of freedom


def truths(centre: dict, n: int) -> list[dict]:
    """The first n twins' truths: Halton points (bases 2, 3) from index 1 over the box around ``centre``."""
    u = np.array([[halton(i, 2), halton(i, 3)] for i in range(1, n + 1)])
    s00 = centre["s00"] * (BOX["s00"][0] + u[:, 0] * (BOX["s00"][1] - BOX["s00"][0]))
    alpha = BOX["alpha"][0] + u[:, 1] * (BOX["alpha"][1] - BOX["alpha"][0])
    return [{"s00": float(a), "alpha": float(b)} for a, b in zip(s00, alpha)]


def inside(params: dict, cov, names, truth: dict) -> dict:
    """Per parameter |error| / sigma, whether each is <= 2, and the joint Mahalanobis test."""
    d = np.array([params[n] - truth[n] for n in names])
    cov = np.asarray(cov, float)
    sd = np.sqrt(np.diag(cov))
    z = np.abs(d) / sd
    try:
        m2 = float(d @ np.linalg.solve(cov, d))
    except np.linalg.LinAlgError:
        m2 = math.inf
    return {"sigmas": dict(zip(names, z.tolist())), "inside": bool(np.all(z <= 2.0)), "joint": m2 <= CHI2_2D_95,
            "mahalanobis2": m2}


def binomial_ci(k: int, n: int) -> tuple[float, float]:
    """Wilson 95 % interval of a proportion k / n."""
    if n == 0:
        return math.nan, math.nan
    z, p = 1.96, k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return c - h, c + h


def run_twin(spec, fwd, ref, truth: dict, history_every: int = 0) -> dict:
    t0 = time.perf_counter()
    targets = twin_targets(spec, ref, truth, history_every, history_end=min(fwd.steps, ref.steps))
    t_targets = time.perf_counter() - t0
    res = inverse.fit(dataclasses.replace(spec, init=dict(spec.init)), models=inverse.Models(fwd, ref),
                      targets=targets, max_iter=spec.optimizer["max_iter"])
    history = [{"absorbed_energy_history": list(t.absorbed_energy_history), "history_steps": list(t.history_steps)}
               if t.history_steps else {} for t in targets]
    return {"truth": truth, "targets": [t.perforation_radius for t in targets], "targets_s": t_targets,
            **({"history_targets": history} if history_every else {}),
            "params": res.params, "stderr": res.stderr, "covariance": np.asarray(res.covariance).tolist(),
            "names": res.names, "converged": res.converged, "reason": res.reason, "wall_s": res.wall_s,
            "iterations": res.iterations, "loss": res.loss, "trend_loss": res.settings.get("trend_loss"),
            "row_sigmas": [s for *_, s in res.rows], "measured": [v for _, _, v, _ in res.rows],
            "jacobian_prior": res.settings.get("jacobian_prior"), "roughness": res.settings["roughness"],
            "uncertainty": res.settings.get("uncertainty"),
            "bounds": res.settings["bounds"],
            **({k: res.settings[k] for k in ("basins", "within_noise", "best_basin", "basin_covariance", "survey")}
               if "basins" in res.settings else {}),
            "points": [{"params": h.params, "predictions": h.predictions, "loss": h.loss} for h in res.history],
            **inside(res.params, res.covariance, res.names, truth)}


def _points(t: dict):
    """The finite points of one twin's fit: z [p, n] (optimiser coordinates), r [p, m] (weighted residuals
    at the final sigmas, as the fit ranked them) and the bounds."""
    names = t["names"]
    bnd = transforms.bounds_for(names, {n: tuple(b) for n, b in t["bounds"].items()})
    pts = [q for q in t["points"] if math.isfinite(q["loss"])]
    z = np.array([[float(transforms.to_unconstrained(q["params"], bnd)[n]) for n in names] for q in pts])
    d = np.array([q["predictions"] for q in pts]) - np.array(t["measured"])
    return z, d / _row_sigmas(t, d, np.array([q["loss"] for q in pts])), bnd


def _row_sigmas(t: dict, d, loss):
    """The rows' sigmas; twins saved before they were recorded get them back from the losses,
    2 loss_j = sum_i d_ji^2 / sigma_i^2 over the points j (exact: the fit saved each loss)."""
    if "row_sigmas" in t:
        return np.array(t["row_sigmas"])
    w = np.linalg.lstsq(d ** 2, 2.0 * loss, rcond=None)[0]
    return 1.0 / np.sqrt(w)


def rescore(t: dict, rule: str) -> np.ndarray:
    """The covariance (physical units) that ``rule`` gives at the twin's reported point, from its saved points:
    "reported" (the fit's own: the trend through the points within 3 x roughness, the prior weighing one
    point), "probe" (that one widened by `inverse.uncertainty.probe_long_axis`, from ``--probe``),
    "ensemble" (the probe's, or the reported one, widened where the members' correlated noise says so,
    `inverse.uncertainty.ensemble_covariance`, from ``--members``),
    "prior" (the smooth model's Jacobian at the start, inflated by the trend's chi^2), "smooth" (its
    Jacobian at the reported point, from ``--smooth-at-best``), "corrected" (the trend's information less
    what the noise in its fitted slopes adds), "wide" (the same trend with a kernel 3 x as wide),
    "profile" (the reported one, each sigma widened to half the extent of the points whose trend loss
    is within 2 of the best), "map" (the probe's, or the reported one, widened to the posterior of the
    loss mapped around the reported point, `inverse.uncertainty.posterior_map`, from ``--map``, or the
    reported one of a fit with uncertainty = "map").  NaN where a rule's data was not computed for this
    twin."""
    names = t["names"]
    z, r, bnd = _points(t)
    rough, prior = t["roughness"], np.array(t["jacobian_prior"])
    zb = transforms.to_unconstrained(t["params"], bnd)
    zbf = np.array([float(zb[n]) for n in names])
    if rule == "reported":
        return np.asarray(t["covariance"], float)
    if rule == "map" and "map" not in t and (t.get("uncertainty") or {}).get("rule") == "map":
        return np.asarray(t["covariance"], float)  # fitted with uncertainty = "map": the reported one
    if rule in ("probe", "map"):
        return np.asarray(t[rule]["covariance"], float) if rule in t else np.full((len(names),) * 2, np.nan)
    b = int(np.argmin(np.sum((z - zbf) ** 2, axis=1)))
    C, Js = local_trends(z, r, prior, rough)
    if rule == "ensemble":  # what the fit reported, widened by the members' correlated noise (--members)
        if "near_members" not in t:
            return np.full((len(names), len(names)), np.nan)
        base = rescore(t, "probe") if "probe" in t else np.asarray(t["covariance"], float)
        pts = [q for q in t["points"] if math.isfinite(q["loss"])]
        sig = _row_sigmas(t, np.array([q["predictions"] for q in pts]) - np.array(t["measured"]),
                          np.array([q["loss"] for q in pts]))
        dev = np.stack([(np.array(q["members"]) - np.mean(q["members"], axis=1, keepdims=True)) / sig[:, None]
                        for q in t["near_members"]])
        b = int(np.argmin(np.sum((z - zbf) ** 2, axis=1)))
        _, Js = local_trends(z, r, prior, rough)
        cz = ensemble_covariance(Js[b], dev, dev.shape[2], np.ones(len(sig), bool), np.zeros(len(sig)))
        dd = transforms.jacobian_diag(zb, bnd)
        D = np.array([float(dd[k]) for k in names])
        return wider(base, np.outer(D, D) * cz)
    if rule == "prior":
        return gauss_newton_covariance(prior, C[b], zb, bnd, names)
    if rule == "smooth":
        if "smooth_jacobian" not in t:
            return np.full((len(names), len(names)), np.nan)
        return gauss_newton_covariance(np.array(t["smooth_jacobian"]), C[b], zb, bnd, names)
    if rule == "corrected":  # the trend's information less what the noise in its fitted slopes adds to it
        dz = z - z[b]
        w = np.exp(-0.5 * np.sum(dz ** 2, axis=1) / (3.0 * rough) ** 2)
        X = np.hstack([np.ones((len(z), 1)), dz])
        A = X.T @ (w[:, None] * X) + rough ** 2 * np.diag([0.0] + [1.0] * len(names))
        Ai = np.linalg.inv(A)
        G = (Ai @ X.T @ ((w ** 2)[:, None] * X) @ Ai)[1:, 1:]
        J = Js[b]
        F = J.T @ J - J.shape[0] * NOISE * G
        if np.linalg.eigvalsh(F).min() <= 0:
            return np.full((len(names), len(names)), np.inf)
        cz = np.linalg.inv(F) * max(1.0, float(C[b] @ C[b]) / max(J.shape[0] - len(names), 1))
        dd = transforms.jacobian_diag(zb, bnd)
        D = np.diag([float(dd[k]) for k in names])
        return D @ cz @ D
    if rule == "wide":
        dz = z - z[b]
        c, J = fit_trend(dz, r, np.exp(-0.5 * np.sum(dz ** 2, axis=1) / (9.0 * rough) ** 2), prior, rough ** 2)
        return gauss_newton_covariance(J, c, zb, bnd, names)
    if rule == "profile":
        cov = np.asarray(t["covariance"], float)
        tl = 0.5 * np.sum(C ** 2, axis=1)
        ok = tl <= tl[b] + 2.0
        th = np.array([[float(transforms.to_physical(dict(zip(names, map(float, zi))), bnd)[n]) for n in names]
                       for zi in z[ok]])
        half = np.max(np.abs(th - np.array([t["params"][n] for n in names])), axis=0) / 2.0
        sd = np.sqrt(np.diag(cov))
        scale = np.maximum(1.0, half / sd)
        return cov * np.outer(scale, scale)
    raise ValueError(rule)


RULES = ("reported", "probe", "ensemble", "map", "prior", "smooth", "corrected", "wide", "profile")
NOISE = 0.5  # a point's residual noise variance in sigma units: the model's half of a row's variance, the
# targets having given no sigma (their measurement sigma is then the model's standard error)


def _objective(spec, t: dict, forward, reference=None):
    """The saved twin's objective again (its targets, the fit's sigmas, the file's impact points), its
    contact lists sized at the reported point, and the bounds."""
    names = t["names"]
    bnd = transforms.bounds_for(names, {n: tuple(b) for n, b in t["bounds"].items()})
    history = t.get("history_targets", [{}] * len(t["targets"]))
    targets = [inverse.Target(tg.overrides, perforation_radius=r, label=tg.label, **h)
               for tg, r, h in zip(spec.targets, t["targets"], history)]
    obj = inverse.Objective(forward, targets, names, bnd, reference=reference, impact_points=spec.impact_points)
    pts = [q for q in t["points"] if math.isfinite(q["loss"])]
    d = np.array([q["predictions"] for q in pts]) - np.array(t["measured"])
    obj.sigma, obj.model_sigma = _row_sigmas(t, d, np.array([q["loss"] for q in pts])), np.zeros(len(d[0]))
    obj.resize(t["params"])
    return obj, bnd


def smooth_at_best(spec, fwd, ref, t: dict) -> list:
    """The smooth model's Jacobian of the twin's weighted residuals at its reported point (one derivative
    run, at the same sigmas as the fit): the trend's slope without the sharp radius's rough part."""
    obj, bnd = _objective(spec, t, fwd, ref)
    ev = obj.evaluate(transforms.to_unconstrained(t["params"], bnd), jacobian=True)
    return np.asarray(ev.jacobian).tolist()


def analyse(data: dict) -> None:
    twins = data["twins"]
    n = len(twins)
    if not n:
        print("no twins saved yet")
        return
    t_names = twins[0]["names"]
    print(f"{data['file']} {' '.join(data['set'])}: {n} twins, each from the file's init; float64, this machine")
    print("| twin | truth s00, alpha | estimate s00, alpha | error s00 %, alpha | reported 1 sigma s00 %, alpha | "
          "|error| / sigma | inside 2 sigma | wall s | end |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, t in enumerate(twins):
        tr, p, sd = t["truth"], t["params"], t["stderr"]
        print(f"| {i} | {tr['s00']:.5f}, {tr['alpha']:.3f} | {p['s00']:.5f}, {p['alpha']:.3f} | "
              f"{100 * (p['s00'] / tr['s00'] - 1):+.2f}, {p['alpha'] - tr['alpha']:+.4f} | "
              f"{100 * sd['s00'] / p['s00']:.2f}, {sd['alpha']:.4f} | "
              f"{t['sigmas']['s00']:.1f}, {t['sigmas']['alpha']:.1f} | {'yes' if t['inside'] else 'no'} | "
              f"{t['wall_s']:.0f} | {'converged' if t['converged'] else t['reason']} |")
    for label, keyname in (("both parameters inside 2 sigma", "inside"), ("inside the joint 95 % ellipse", "joint")):
        k = sum(bool(t[keyname]) for t in twins)
        lo, hi = binomial_ci(k, n)
        print(f"{label}: {k}/{n} = {100 * k / max(n, 1):.0f} % (95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)")
    if all("probe" in t for t in twins):
        k = sum(inside(t["params"], rescore(t, "probe"), t["names"], t["truth"])["inside"] for t in twins)
        lo, hi = binomial_ci(k, n)
        print(f"with the probes (uncertainty = 'probe', the default since): both inside 2 sigma {k}/{n} = "
              f"{100 * k / n:.0f} % (95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)")
    print("\n| uncertainty rule (same fits) | s00 inside 2 sigma | alpha inside 2 sigma | both | joint 95 % | "
          "median 1 sigma s00 %, alpha |\n|---|---|---|---|---|---|")
    for rule in RULES:
        covs = [(t, rescore(t, rule)) for t in twins]
        covs = [(t, c) for t, c in covs if not np.any(np.isnan(c))]  # "probe", "smooth": only where computed
        if not covs:
            continue
        m = len(covs)
        sc = [inside(t["params"], c, t["names"], t["truth"]) for t, c in covs]
        sd = np.array([np.sqrt(np.diag(c)) for _, c in covs])
        s00 = np.array([t["params"]["s00"] for t, _ in covs])
        ins = [sum(x["sigmas"][k] <= 2 for x in sc) for k in ("s00", "alpha")]
        med = (np.median(100 * sd[:, t_names.index("s00")] / s00), np.median(sd[:, t_names.index("alpha")]))
        print(f"| {rule} | {ins[0]}/{m} | {ins[1]}/{m} | {sum(x['inside'] for x in sc)}/{m} | "
              f"{sum(x['joint'] for x in sc)}/{m} | {med[0]:.2f}, {med[1]:.4f} |")
    if any("probe" in t for t in twins):
        print("\n| twin | loss at the reported point | at the truth (0.5 x Mahalanobis^2 predicts) | probes: "
              "sigmas along the long axis, loss rise | stretch |\n|---|---|---|---|---|")
        for i, t in enumerate(twins):
            if "probe" in t:
                pr = t["probe"]
                print(f"| {i} | {t['loss']:.3g} | {pr['truth_loss']:.3g} ({0.5 * t['mahalanobis2']:.3g}) | "
                      + ", ".join(f"{q['sigmas']:+g}: {q['rise']:.3g}" for q in pr["probes"])
                      + f" | {pr['stretch']:.2f}{'' if all(pr['closed']) else ' (open)'} |")
    es = np.array([100 * (t["params"]["s00"] / t["truth"]["s00"] - 1) for t in twins])
    ea = np.array([t["params"]["alpha"] - t["truth"]["alpha"] for t in twins])
    print(f"error over the twins: s00 rms {np.sqrt(np.mean(es ** 2)):.2f} %, alpha rms {np.sqrt(np.mean(ea ** 2)):.4f}; "
          f"within the goal (3 %, 0.03): {int(np.sum((np.abs(es) <= 3) & (np.abs(ea) <= 0.03)))}/{n}; "
          f"median wall {np.median([t['wall_s'] for t in twins]):.0f} s")


def near_members(spec, ref, t: dict, n: int) -> list:
    """The members (each impact point's predictions) at the ``n`` saved points nearest the reported one
    within 3 x roughness (the reported point first), one residual run each: the noise samples of the
    "ensemble" rule, as `inverse.calibrate` takes them from its own points."""
    names = t["names"]
    z, _, bnd = _points(t)
    zb = transforms.to_unconstrained(t["params"], bnd)
    dist = np.sqrt(np.sum((z - np.array([float(zb[k]) for k in names])) ** 2, axis=1))
    pts = [q for q in t["points"] if math.isfinite(q["loss"])]
    order = [int(i) for i in np.argsort(dist) if dist[i] <= 3.0 * t["roughness"] + 1e-12][:n] or [int(np.argmin(dist))]
    obj, bnd = _objective(spec, t, ref)
    out = []
    for i in order:
        th = pts[i]["params"]
        obj.resize(th)
        ev = obj.evaluate(transforms.to_unconstrained(th, bnd), jacobian=False)
        out.append({"params": th, "members": np.asarray(ev.members).tolist()})
    return out


def probe(spec, ref, t: dict) -> dict:
    """What ``uncertainty = "probe"`` does at the end of a fit, on a twin saved without it: the same
    `inverse.calibrate.probe_covariance` on the saved covariance at the reported point, with the fit's targets
    and sigmas, and one more run at the twin's truth (its loss: 0.5 x the Mahalanobis distance squared if
    the covariance were right)."""
    obj, bnd = _objective(spec, t, ref)
    out = probe_covariance(obj, transforms.to_unconstrained(t["params"], bnd), np.asarray(t["covariance"], float),
                           t["loss"], bnd, t["names"], True)
    out["covariance"] = out["covariance"].tolist()
    obj.resize(t["truth"])
    r = np.asarray(obj.evaluate(transforms.to_unconstrained(t["truth"], bnd), jacobian=False).residuals)
    out["truth_loss"] = 0.5 * float(r @ r)
    return out


def mapped(spec, ref, t: dict) -> dict:
    """What ``uncertainty = "map"`` does at the end of a fit, on a twin saved without it:
    `inverse.calibrate.map_covariance` of the covariance the fit reported (its probe's where one was added) at
    the reported point, with the fit's targets and sigmas."""
    obj, bnd = _objective(spec, t, ref)
    out = map_covariance(obj, transforms.to_unconstrained(t["params"], bnd), mapped_from(t, {}), t["loss"], bnd,
                         t["names"])
    out["covariance"] = out["covariance"].tolist()
    return out


def mapped_from(t: dict, m: dict) -> np.ndarray:
    """The covariance a twin's map starts from: the one its map ``m`` recorded, else the probes' or the
    reported one (physical units)."""
    if "mapped_covariance" in m:
        return np.asarray(m["mapped_covariance"], float)
    return np.asarray(t["probe"]["covariance"] if "probe" in t else t["covariance"], float)


def remapped(t: dict) -> dict:
    """The saved map of one twin again through the present `inverse.uncertainty.posterior_map`, its losses
    replayed from the saved points (no runs): the rule's covariance after a change of how it reads them."""
    names = t["names"]
    bnd = transforms.bounds_for(names, {n: tuple(b) for n, b in t["bounds"].items()})
    zb = transforms.to_unconstrained(t["params"], bnd)
    dd = transforms.jacobian_diag(zb, bnd)
    D = np.array([float(dd[k]) for k in names])
    m = t["map"] if "map" in t else t["uncertainty"]  # added by --map, or the fit's own (uncertainty = "map")
    saved = iter(m["points"][1:])

    def losses(zs):
        got = [next(saved) for _ in zs]
        th = [transforms.to_physical(dict(zip(names, map(float, zi))), bnd) for zi in zs]
        assert all(math.isclose(float(a[n]), q["params"][n], rel_tol=1e-9) for a, q in zip(th, got) for n in names)
        return np.array([t["loss"] + q["rise"] for q in got])

    pm = posterior_map(losses, np.array([float(zb[n]) for n in names]), mapped_from(t, m) / np.outer(D, D),
                       t["loss"])
    return dict(m, covariance=(np.outer(D, D) * pm.cz).tolist(), closed=pm.closed, lowest_rise=pm.lowest_rise)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", nargs="?", help="calibration file (TOML) with a [truth] table: the twins' centre")
    ap.add_argument("--set", action="append", default=[], help="scene override, as pdjax calibrate --set")
    ap.add_argument("--twins", type=int, default=12)
    ap.add_argument("--out", type=Path, default=Path("twin_coverage.json"))
    ap.add_argument("--analyse", type=Path, default=None, help="print the table of a saved JSON, run nothing")
    ap.add_argument("--probe", action="store_true", help="only add, per saved twin, what uncertainty = 'probe' "
                    "gives (2-8 runs of the ensemble along the reported covariance's long axis) and the loss at its "
                    "truth (one more) to --out")
    ap.add_argument("--history-every", type=int, default=0, help="each target also gives its absorbed-energy "
                    "history at every N-th step while a window does >= 1 %% of the work (0: radii only)")
    ap.add_argument("--members", type=int, default=0, help="only add, per saved twin, the members at its N saved "
                    "points nearest the reported one (N residual runs; the 'ensemble' rule) to --out")
    ap.add_argument("--map", action="store_true", help="only add, per saved twin, what uncertainty = 'map' gives "
                    "(rings of 8 points around the reported point, one batched call each) to --out")
    ap.add_argument("--smooth-at-best", action="store_true", help="only add the smooth model's Jacobian at each "
                    "saved twin's reported point (the 'smooth' rule of the table) to --out")
    ap.add_argument("--remap", type=Path, default=None, help="recompute the 'map' rule of every twin in a saved "
                    "JSON from its saved points with the present posterior_map (no runs), save it and print the table")
    args = ap.parse_args(argv)
    if args.remap:
        data = json.loads(args.remap.read_text())
        for t in data["twins"]:
            if "map" in t or (t.get("uncertainty") or {}).get("rule") == "map":
                t["map"] = remapped(t)
        args.remap.write_text(json.dumps(data, indent=1, default=float))
        analyse(data)
        return
    if args.analyse:
        analyse(json.loads(args.analyse.read_text()))
        return
    if args.file is None:
        ap.error("give a calibration file (or --analyse FILE)")
    spec = load_spec(args.file, args.set)
    if set(spec.truth) != {"s00", "alpha"}:
        raise SystemExit(f"{args.file}: needs a [truth] table with s00 and alpha (the twins' centre)")
    fwd, ref = build_models(spec)
    if ref is None:
        raise SystemExit(f"{args.file}: residuals = 'smooth': the twins' targets come from the sharp model")
    data = {"file": args.file, "set": args.set, "impact_points": spec.impact_points,
            "history_every": args.history_every, "twins": []}
    if args.out.exists():
        old = json.loads(args.out.read_text())
        if (old["file"], old["set"], old.get("history_every", 0)) != (data["file"], data["set"], args.history_every):
            raise SystemExit(f"{args.out}: saved for {old['file']} {old['set']} with history_every "
                             f"{old.get('history_every', 0)}; give another --out")
        data["twins"] = old["twins"]
    extra = {"probe": lambda t: probe(spec, ref, t), "near_members": lambda t: near_members(spec, ref, t, args.members),
             "smooth_jacobian": lambda t: smooth_at_best(spec, fwd, ref, t), "map": lambda t: mapped(spec, ref, t)}
    key = "probe" if args.probe else "near_members" if args.members else "smooth_jacobian" if args.smooth_at_best \
        else "map" if args.map else None
    if key:  # add one measurement to every saved twin that lacks it, saving after each
        for i, t in enumerate(data["twins"]):
            if key not in t:
                t0 = time.perf_counter()
                t[key] = extra[key](t)
                t[f"{key}_s"] = time.perf_counter() - t0
                args.out.write_text(json.dumps(data, indent=1, default=float))
                print(f"twin {i}: {key} in {t[f'{key}_s']:.0f} s", flush=True)
        analyse(data)
        return
    for i, truth in enumerate(truths(spec.truth, args.twins)):
        if i < len(data["twins"]):
            if data["twins"][i]["truth"] != truth:
                raise SystemExit(f"{args.out}: twin {i} has another truth than this run's; give another --out")
            continue
        t = run_twin(spec, fwd, ref, truth, args.history_every)
        data["twins"].append(t)
        args.out.write_text(json.dumps(data, indent=1, default=float))
        print(f"twin {i}: truth s00 {truth['s00']:.5f} alpha {truth['alpha']:.3f}; estimate {t['params']['s00']:.5f} "
              f"+- {t['stderr']['s00']:.5f}, {t['params']['alpha']:.3f} +- {t['stderr']['alpha']:.4f}; "
              f"{t['sigmas']['s00']:.1f} and {t['sigmas']['alpha']:.1f} sigma; {t['wall_s']:.0f} s, "
              f"{'converged' if t['converged'] else t['reason']}", flush=True)
    analyse(data)
    print(f"twins: {args.out}")


if __name__ == "__main__":
    main()
