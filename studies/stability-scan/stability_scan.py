"""Stability on stiff and extreme cases (issue 13, part 2): where the solver breaks, and what the guard says.

    python studies/stability-scan/stability_scan.py --json studies/stability-scan/stability_scan.json  # the scan, plate-impact
    python studies/stability-scan/stability_scan.py --plate reduced --json out.json                    # the scan, 985-node plate
    python studies/stability-scan/stability_scan.py --corners                                          # corners, reduced plate (CI)
    python studies/stability-scan/stability_scan.py --analyse studies/stability-scan/stability_scan.json --plot docs/stability.png

Forward cases: indenter stiffness k x impact speed x time step (a multiple of the scene's sharp limit
2/omega_max, `pdjax.stability`) x float32/float64 x sharp/smooth damage, each through `pdjax.run` with
its energy guard (frames every ``--every`` steps) until the sphere has passed the plate
(`pdjax.forward.hole_steps`, capped at ``--max-steps``).  Each case ends as:

- ``ok``: ran through, and its end state passes the checks below;
- ``stopped``: the guard stopped it; the suggested time step is then run over the same physical time,
  and the case is ``stopped, fix works`` or ``stopped, fix fails``;
- ``silent``: ran through but is wrong without a message (``warned`` when the set-up's warnings,
  `pdjax.stability.StepLimits.warnings`, said so before the run): not finite, or the energy balance
  (E - E0 - W) / (|E0| + |W|) above the guard's own bound 1 at the end;
- ``error``: any other exception (its message kept).

Two flags mark runs that passed but deserve a look: ``deep``, the indenter deeper than its
penalty's stability limit p_max (`pdjax.stability.step_limits`) at some frame, and ``fast``, a
node faster than ``FAST`` times the impact speed.  Gradient cases (smooth damage, ``jax.grad`` of the smooth
perforation radius w.r.t. s00 and alpha through `pdjax.forward`): ``ok`` (finite), ``refused``
(`Forward.check` raised, with its message), or ``silent`` (a NaN or inf gradient, or a forward that
blew up, with no message).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import re
import sys
import tempfile
import time
from pathlib import Path

STIFFNESS = (1e17, 1e18, 1e19, 1e20, 1e21, 1e22)
SPEEDS = (100.0, 300.0, 1000.0, 3000.0)
DT_FACTORS = (0.5, 0.65, 0.9, 1.1, 2.0)  # of the sharp limit (the scenes' 1e-7 s is 0.65 of it)
REDUCED_CORNERS = ([1e17, 1e22], [300.0, 3000.0], [0.65, 2.0])  # --reduced: stiffness, speeds, dt factors
REDUCED = ["target.radius=0.004", "clamp.0.radius=0.003"]  # the 985-node plate of the tests
FAST = 20.0  # fastest node, in impact speeds, that flags a run (debris reaches about 6)


def scene_sets(base: list[str], k: float, speed: float, dt: float, steps: int, every: int, dtype: str,
               damage: str) -> list[str]:
    return base + [f"indenter.stiffness={k!r}", f"indenter.velocity=[0,{-speed!r},0]", f"run.dt={dt!r}",
                   f"run.steps={steps}", f"run.output_every={min(every, steps)}", f"run.dtype={dtype}",
                   f"damage.model={damage}", "material.alpha=0.25"]


def sharp_limit(base: list[str]) -> float:
    import pdjax
    from pdjax.stability import step_limits

    sim = pdjax.setup(pdjax.load_scene("plate-impact", base))
    return step_limits(sim.model, sim.params, False).sharp


def steps_for(base: list[str], speed: float, dt: float, cap: int) -> int:
    import pdjax
    from pdjax.forward import hole_steps

    scene = pdjax.load_scene("plate-impact", base + [f"run.dt={dt!r}", f"indenter.velocity=[0,{-speed!r},0]"])
    return max(1, min(cap, hole_steps(scene)))


def run_case(sets: list[str], speed: float) -> dict:
    """One pdjax.run with the guard: its status and what the frames show."""
    import h5py
    import numpy as np

    import pdjax
    from pdjax.stability import UnstableRunError

    out = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "case.h5"
        said: list[str] = []
        try:
            sim = pdjax.setup(pdjax.load_scene("plate-impact", sets))
            res = pdjax.run(sim, output=path, progress=False, log=said.append)
            out["status"] = "ran"
            out["limits_p_max"] = res.limits.indenter_penetration_max if res.limits else None
        except UnstableRunError as e:
            out["status"] = "stopped"
            msg = str(e)
            out["message"] = msg.splitlines()[0]
            m = re.search(r"try ([0-9.eE+-]+) s", msg) or re.search(r"and run\.dt = ([0-9.eE+-]+) s", msg)
            out["suggested_dt"] = float(m.group(1)) if m else None
            m = re.search(r"Rerun with indenter\.stiffness = ([0-9.eE+-]+)", msg)  # a soft indenter (stability.diagnose)
            out["suggested_stiffness"] = float(m.group(1)) if m else None
            out["stopped_at"] = int(re.search(r"step (\d+)", msg).group(1))
        except Exception as e:  # noqa: BLE001 - the scan records whatever happens
            out["status"] = "error"
            out["message"] = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
            return out
        finally:
            out["warnings"] = [w.removeprefix("WARNING: ") for w in said if w.startswith("WARNING: ")]
        with h5py.File(path, "r") as f:
            obs = {k: f[f"observables/{k}/value"][()] for k in f["observables"]}
            e, w = obs["total_energy"], obs["indenter_work"]
            budget = abs(e[0]) + np.abs(w)
            excess = (e - e[0] - w) / np.where(budget > 0, budget, 1.0)
            out["energy_excess_end"] = float(excess[-1])
            out["energy_excess_max"] = float(np.max(excess))
            out["max_penetration"] = float(np.max(obs["indenter_penetration"]))
            out["max_speed_ratio"] = float(np.max(obs["max_speed"]) / speed)
            dmg = f["particles/target/damage/value"][-1]
            out["mean_damage"] = float(np.mean(dmg))
            out["finite"] = bool(np.all(np.isfinite(f["particles/target/position/value"][-1])))
            out["frames"] = int(len(e))
    out["seconds"] = time.perf_counter() - t0
    return classify(out)


def classify(case: dict) -> dict:
    """``case`` with the status its measurements give (see the module doc); a rerun's too."""
    if "rerun" in case:
        case["rerun"] = classify(case["rerun"])
        case["status"] = "stopped, fix works" if case["rerun"]["status"] == "ok" else "stopped, fix fails"
        return case
    if case["status"] not in ("ran", "ok", "warned", "silent"):
        return case
    p_max = case.get("limits_p_max")
    case["flags"] = ([] if p_max is None or case["max_penetration"] <= p_max else ["deep"]) + (
        ["fast"] if case["max_speed_ratio"] > FAST else [])
    wrong = not case["finite"] or case["energy_excess_end"] > 1.0
    case["status"] = ("warned" if case.get("warnings") else "silent") if wrong else "ok"
    return case


def _key(r: dict) -> tuple:
    return (r["kind"], r["stiffness"], r["speed"], r["dt_factor"], r["dtype"], r["damage"])


def _fresh() -> None:
    """Free the compiled programs between cases: a scan compiles hundreds (a chunk per length, a
    config per contact-list size), and a process holding them all died in LLVM with 'Cannot allocate
    memory' after 86 cases (the code mappings, see pdjax.clear_caches)."""
    import pdjax

    pdjax.clear_caches()


def forward_scan(base, args, limit, done: dict) -> list[dict]:
    rows = []
    grid = itertools.product(args.stiffness, args.speeds, args.dt_factors, args.dtypes, args.damage)
    for k, speed, factor, dtype, damage in grid:
        if ("forward", k, speed, factor, dtype, damage) in done:
            rows.append(done[("forward", k, speed, factor, dtype, damage)])
            continue
        _fresh()
        dt = factor * limit
        steps = steps_for(base, speed, dt, args.max_steps)
        case = dict(kind="forward", stiffness=k, speed=speed, dt_factor=factor, dt=dt, steps=steps, dtype=dtype,
                    damage=damage)
        case.update(run_case(scene_sets(base, k, speed, dt, steps, args.every, dtype, damage), speed))
        if case["status"] == "stopped" and (case.get("suggested_dt") or case.get("suggested_stiffness")):
            dt2 = case.get("suggested_dt") or dt
            k2 = case.get("suggested_stiffness") or k
            steps2 = max(1, int(math.ceil(steps * dt / dt2)))  # the same physical time
            again = run_case(scene_sets(base, k2, speed, dt2, steps2, args.every, dtype, damage), speed)
            case = classify({**case, "rerun": {"dt": dt2, "stiffness": k2, "steps": steps2, **again}})
        rows.append(case)
        print(json.dumps(case), flush=True)
    return rows


def gradient_case(base, k, speed, dt, steps, dtype) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import pdjax
    from pdjax.forward import ForwardError, make_forward

    t0 = time.perf_counter()
    sim = pdjax.setup(pdjax.load_scene("plate-impact", scene_sets(base, k, speed, dt, steps, steps, dtype, "smooth")))
    out = {}
    try:
        fwd = make_forward(sim, devices=None).sized_for([{}])
        th = {"s00": jnp.asarray(0.00627, sim.model.x0.dtype), "alpha": jnp.asarray(0.25, sim.model.x0.dtype)}
        (r, o), g = jax.value_and_grad(lambda t: (fwd(t).perforation_radius, fwd(t)), has_aux=True)(th)
        out["radius_mm"] = 1e3 * float(r)
        out["grad"] = {key: float(v) for key, v in g.items()}
        finite = bool(np.all([np.isfinite(v) for v in out["grad"].values()]))
        try:
            fwd.check(o)
            out["status"] = "ok" if finite else "silent"
        except ForwardError as e:
            out["status"] = "refused"
            out["message"] = str(e).splitlines()[0]
    except ForwardError as e:  # sizing the contact list runs the scene through pdjax run's core
        out["status"] = "refused"
        out["message"] = str(e).splitlines()[0]
    except Exception as e:  # noqa: BLE001
        out["status"] = "error"
        out["message"] = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
    out["seconds"] = time.perf_counter() - t0
    return out


def gradient_scan(base, args, limit, done: dict) -> list[dict]:
    rows = []
    for k, speed, factor, dtype in itertools.product(args.grad_stiffness, args.grad_speeds, args.dt_factors,
                                                     args.dtypes):
        if ("gradient", k, speed, factor, dtype, "smooth") in done:
            rows.append(done[("gradient", k, speed, factor, dtype, "smooth")])
            continue
        _fresh()
        dt = factor * limit
        steps = steps_for(base, speed, dt, args.grad_steps)
        case = dict(kind="gradient", stiffness=k, speed=speed, dt_factor=factor, dt=dt, steps=steps, dtype=dtype,
                    damage="smooth")
        case.update(gradient_case(base, k, speed, dt, steps, dtype))
        rows.append(case)
        print(json.dumps(case), flush=True)
    return rows


def table(rows: list[dict]) -> str:
    """Markdown: one line per (kind, dtype, damage, dt factor), the outcome of each stiffness x speed."""
    out = ["| kind | dtype | damage | dt / limit | " + " | ".join(f"k {k:.0e}" for k in
                                                                   sorted({r['stiffness'] for r in rows})) + " |"]
    out.append("|" + "---|" * (4 + len({r['stiffness'] for r in rows})))
    short = {"ok": "ok", "stopped, fix works": "stop>ok", "stopped, fix fails": "stop>FAIL", "silent": "SILENT",
             "warned": "warned",
             "refused": "refused", "error": "ERROR", "stopped": "stop"}
    keys = sorted({(r["kind"], r["dtype"], r["damage"], r["dt_factor"]) for r in rows})
    for kind, dtype, damage, f in keys:
        cells = []
        for k in sorted({r["stiffness"] for r in rows}):
            got = [r for r in rows if (r["kind"], r["dtype"], r["damage"], r["dt_factor"], r["stiffness"]) ==
                   (kind, dtype, damage, f, k)]
            cells.append(" ".join(f"{int(r['speed'])}:{short.get(r['status'], r['status'])}" + _flags(r)
                                  for r in sorted(got, key=lambda r: r["speed"])) or "-")
        out.append(f"| {kind} | {dtype} | {damage} | {f:g} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def _flags(r: dict) -> str:
    flags = r.get("rerun", r).get("flags") or []
    return f"({','.join(flags)})" if flags else ""


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"ok": "tab:green", "stopped, fix works": "tab:blue", "stopped, fix fails": "tab:orange",
               "warned": "gold", "silent": "tab:red", "error": "black", "refused": "tab:purple"}
    fwd = [r for r in rows if r["kind"] == "forward"]
    factors = sorted({r["dt_factor"] for r in fwd})
    fig, axes = plt.subplots(1, len(factors), figsize=(3.2 * len(factors), 3.2), sharey=True, squeeze=False)
    for ax, f in zip(axes[0], factors):
        sub = [r for r in fwd if r["dt_factor"] == f]
        combos = sorted({(r["dtype"], r["damage"]) for r in sub})
        for i, (dtype, damage) in enumerate(combos):  # one small offset per dtype x damage combination
            dx = (i - (len(combos) - 1) / 2) * 0.12
            for r in (r for r in sub if (r["dtype"], r["damage"]) == (dtype, damage)):
                ax.scatter(math.log10(r["stiffness"]) + dx, r["speed"], c=colours.get(r["status"], "grey"), s=28,
                           marker="os^v"[i % 4])
        ax.set_yscale("log")
        ax.set_title(f"dt = {f:g} x sharp limit", fontsize=9)
        ax.set_xlabel("log10 indenter stiffness k")
    axes[0][0].set_ylabel("impact speed (m/s)")
    handles = [axes[0][-1].scatter([], [], c=c, label=status, s=20) for status, c in colours.items()]
    fig.legend(handles=handles, fontsize=7, loc="center right")
    fig.suptitle("Forward runs: outcome under the energy guard (markers: dtype x damage)", fontsize=9)
    fig.tight_layout(rect=(0, 0, 0.88, 1))
    fig.savefig(path, dpi=120)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plate", choices=["full", "reduced"], default="full",
                    help="plate-impact as it is (6285 nodes) or reduced to radius 4 mm (985 nodes)")
    ap.add_argument("--corners", action="store_true", help="only the corners, on the reduced plate, float64")
    ap.add_argument("--stiffness", type=float, nargs="+", default=list(STIFFNESS))
    ap.add_argument("--speeds", type=float, nargs="+", default=list(SPEEDS))
    ap.add_argument("--dt-factors", type=float, nargs="+", default=list(DT_FACTORS))
    ap.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    ap.add_argument("--damage", nargs="+", default=["sharp", "smooth"])
    ap.add_argument("--grad-stiffness", type=float, nargs="+", default=[1e17, 1e20, 1e22])
    ap.add_argument("--grad-speeds", type=float, nargs="+", default=[300.0, 3000.0])
    ap.add_argument("--grad-steps", type=int, default=120, help="cap on the differentiated steps")
    ap.add_argument("--no-gradient", action="store_true")
    ap.add_argument("--max-steps", type=int, default=800)
    ap.add_argument("--every", type=int, default=20, help="steps between the guard's checks (run.output_every)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--plot", type=Path)
    ap.add_argument("--analyse", type=Path, help="print the table (and --plot) of a saved scan")
    ap.add_argument("--resume", type=Path, help="the printed output of a scan that stopped: its cases are kept")
    args = ap.parse_args(argv)
    import pdjax

    pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off
    if args.analyse:  # classified again: the rules may have changed since
        rows = [classify(r) if r["kind"] == "forward" else r for r in json.loads(args.analyse.read_text())["rows"]]
    else:
        reduced = args.corners or args.plate == "reduced"
        base = REDUCED if reduced else []
        if args.corners:  # the corners, in float64 with sharp damage (the gradient: smooth)
            args.stiffness, args.speeds, args.dt_factors = REDUCED_CORNERS
            args.dtypes, args.damage, args.max_steps = ["float64"], ["sharp"], min(args.max_steps, 200)
            args.grad_stiffness, args.grad_speeds = [1e22], [3000.0]
        limit = sharp_limit(base)
        print(f"plate-impact{' (reduced)' if reduced else ''}: sharp limit {limit:.4g} s", flush=True)
        t0 = time.perf_counter()
        done = {}
        if args.resume:  # the cases a scan that stopped printed already
            done = {_key(r): r for r in (json.loads(ln) for ln in args.resume.read_text().splitlines()
                                         if ln.startswith("{"))}
        rows = forward_scan(base, args, limit, done)
        if not args.no_gradient:
            rows += gradient_scan(base, args, limit, done)
        print(f"scan: {len(rows)} cases in {time.perf_counter() - t0:.0f} s")
        if args.json:
            args.json.write_text(json.dumps({"sharp_limit": limit, "reduced": reduced, "corners": args.corners,
                                             "rows": rows}, indent=1))
    print(table(rows))
    counts = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    print("outcomes: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
    if args.plot:
        plot(rows, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
