"""Does a calibration file give the same answer from any start?  Issue 31's goal: from the file's own
start and from the four corners of the default bounds' central region (s00 x 0.7 and x 1.3 of the
paper's 0.00627, alpha 0.05 and 0.45), the same answer or the same set of basins.

    python studies/calibration-survey/start_corners.py examples/twin.toml \\
        --out studies/calibration-survey/start_corners_twin.json
    python studies/calibration-survey/start_corners.py examples/twin.toml --set target.radius=0.006 \\
        --set clamp.0.radius=0.005 --set run.steps=400 --out start_corners_reduced.json
    python studies/calibration-survey/start_corners.py examples/twin.toml --survey 24 \\
        --out studies/calibration-survey/start_corners_twin_survey.json
    python studies/calibration-survey/start_corners.py --analyse studies/calibration-survey/start_corners_twin.json

Each start is one `inverse.fit` of the file with every other setting as the file has it (the models
built once and reused); float64.  Saves after each start (resumable: starts already in --out are kept)
and prints one row per start: the estimate, its error against the file's [truth] where there is one,
the reported 1 sigma, the loss, the basins a survey reported, the wall time; then whether every pair of
answers lies within 2 of their combined sigmas of each other.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import inverse
import pdjax
from inverse.spec import load_spec

pdjax.enable_x64()

PAPER_S00 = 0.00627
CORNERS = {"s00 x0.7, alpha 0.05": (0.7, 0.05), "s00 x0.7, alpha 0.45": (0.7, 0.45),
           "s00 x1.3, alpha 0.05": (1.3, 0.05), "s00 x1.3, alpha 0.45": (1.3, 0.45)}


def starts(spec) -> dict[str, dict[str, float]]:
    """The file's own start, then the four corners (only s00 and alpha move; other parameters keep theirs)."""
    out = {"file": dict(spec.init)}
    for name, (f, a) in CORNERS.items():
        out[name] = dict(spec.init, s00=PAPER_S00 * f, alpha=a)
    return out


def run_start(spec, models, init: dict) -> dict:
    t0 = time.perf_counter()
    res = inverse.fit(replace(spec, init=init), models=models)
    return {"init": init, "params": res.params, "stderr": res.stderr, "covariance": np.asarray(res.covariance).tolist(),
            "names": res.names, "loss": res.loss, "iterations": res.iterations, "converged": res.converged,
            "reason": res.reason, "wall_s": time.perf_counter() - t0, "basins": res.settings.get("basins"),
            "global_stage": res.settings.get("global_stage"),
            "uncertainty_rule": (res.settings.get("uncertainty") or {}).get("rule")}


def analyse(data: dict) -> None:
    truth = data.get("truth") or {}
    print(f"{data['file']} {' '.join(data['set'])}: {len(data['starts'])} starts, survey = {data.get('survey', 0)}; "
          "float64, this machine")
    print("| start | estimate s00, alpha | error s00 %, alpha | 1 sigma s00 %, alpha | loss | basins | wall s | end |")
    print("|---|---|---|---|---|---|---|---|")
    rows = list(data["starts"].items())
    for name, r in rows:
        p, s = r["params"], r["stderr"]
        err = (f"{100 * (p['s00'] / truth['s00'] - 1):+.2f}, {p['alpha'] - truth['alpha']:+.4f}"
               if {"s00", "alpha"} <= set(truth) else "")
        nb = len(r["basins"]) if r.get("basins") else 1
        print(f"| {name} | {p['s00']:.5f}, {p['alpha']:.3f} | {err} | {100 * s['s00'] / p['s00']:.2f}, "
              f"{s['alpha']:.3f} | {r['loss']:.3g} | {nb} | {r['wall_s']:.0f} | "
              f"{'converged' if r['converged'] else r['reason']} |")
    apart = []
    for (a, ra), (b, rb) in itertools.combinations(rows, 2):
        d = np.array([ra["params"][n] - rb["params"][n] for n in ("s00", "alpha")])
        c = np.array([ra["stderr"][n] ** 2 + rb["stderr"][n] ** 2 for n in ("s00", "alpha")])
        z = np.abs(d) / np.sqrt(c)
        if np.any(z > 2.0):
            apart.append(f"{a} / {b}: {z[0]:.1f}, {z[1]:.1f} combined sigmas")
    print("every pair of answers within 2 combined sigmas" if not apart else
          "answers apart (s00, alpha):\n  " + "\n  ".join(apart))
    ps = np.array([[r["params"]["s00"], r["params"]["alpha"]] for _, r in rows])
    print(f"spread over the starts: s00 {ps[:, 0].min():.5f}-{ps[:, 0].max():.5f} "
          f"({100 * (ps[:, 0].max() / ps[:, 0].min() - 1):.1f} %), alpha {ps[:, 1].min():.3f}-{ps[:, 1].max():.3f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", nargs="?", help="calibration file (TOML)")
    ap.add_argument("--set", action="append", default=[], help="scene override, as pdjax calibrate --set")
    ap.add_argument("--out", type=Path, default=Path("start_corners.json"))
    ap.add_argument("--only", action="append", default=[], help="run only these starts (names as printed)")
    ap.add_argument("--survey", type=lambda v: v if v == "auto" else int(v), default=None,
                    help="replace the file's survey (global stage): auto or a number of points")
    ap.add_argument("--analyse", type=Path, default=None, help="print the table of a saved JSON, run nothing")
    args = ap.parse_args(argv)
    if args.analyse:
        return analyse(json.loads(args.analyse.read_text()))
    if not args.file:
        ap.error("a calibration file is needed unless --analyse is given")
    spec = load_spec(args.file, args.set)
    if args.survey is not None:
        spec = replace(spec, survey=args.survey)
    data = {"file": args.file, "set": args.set, "survey": spec.survey, "truth": dict(spec.truth), "starts": {}}
    if args.out.exists():
        old = json.loads(args.out.read_text())
        if (old["file"], old["set"], old.get("survey", 0)) != (args.file, args.set, spec.survey):
            raise SystemExit(f"{args.out}: saved for {old['file']} {old['set']} survey {old.get('survey', 0)}; "
                             "give another --out")
        data["starts"] = old["starts"]
    models = inverse.build_models(spec)
    for name, init in starts(spec).items():
        if name in data["starts"] or (args.only and name not in args.only):
            continue
        r = run_start(spec, models, init)
        data["starts"][name] = r
        args.out.write_text(json.dumps(data, indent=1, default=float))
        print(f"{name}: s00 {r['params']['s00']:.5f} +- {r['stderr']['s00']:.5f}, alpha {r['params']['alpha']:.3f} "
              f"+- {r['stderr']['alpha']:.3f}; loss {r['loss']:.3g}; {r['wall_s']:.0f} s, "
              f"{'converged' if r['converged'] else r['reason']}", flush=True)
    analyse(data)
    if not all(math.isfinite(r["loss"]) for r in data["starts"].values()):
        print("some starts ended at a non-finite loss")


if __name__ == "__main__":
    main()
