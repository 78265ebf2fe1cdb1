"""The pure forward against `pdjax run` on the same scene, and what sizing its contact list costs
(issue 10, item 5).

    python benchmarks/forward_vs_run.py                       # calibration scene, float64
    python benchmarks/forward_vs_run.py --set run.dtype=float32
    python benchmarks/forward_vs_run.py --scene plate-impact --no-calibration

For each case, in one process: `pdjax.run` (its ms/step is stepping time over steps, redone chunks
included), then ``make_forward(sim).sized_for([{}])`` (wall time: the sizing run and its compiles),
then the sized forward, compiled once and timed on its second call.  `pdjax run` is run twice, once
as the scene says (``contact.fast = "auto"``: the fast nodes' search switches on mid-run) and once
with the search on from step 0, as the sized forward has it, so the per-step comparison is like for
like.  Prints the ratios and the perforation radius of each (they follow the same trajectory up to
the round-off of the contact list's build schedule).
"""

from __future__ import annotations

import argparse
import time

import jax

import pdjax
from pdjax.forward import make_forward

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

CALIBRATION = ["material.alpha=0.25", "indenter.velocity=[0,-200,0]", "run.steps=600"]


def run_ms(scene_name: str, sets: list[str]) -> tuple[float, float, int]:
    sim = pdjax.setup(pdjax.load_scene(scene_name, sets))
    r = pdjax.run(sim, output=None, progress=False, log=None)
    return 1e3 * r.step_s / r.steps, r.metrics["perforation_radius"], r.contact_builds


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="plate-impact")
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--no-calibration", action="store_true", help="the scene as it is, not the calibration scene")
    args = ap.parse_args()
    sets = ([] if args.no_calibration else CALIBRATION) + args.sets
    print(f"{args.scene} {' '.join(sets)}  ({jax.default_backend()}, {jax.device_count()} device)")

    auto_ms, auto_r, auto_builds = run_ms(args.scene, sets)
    sim = pdjax.setup(pdjax.load_scene(args.scene, sets))
    t0 = time.perf_counter()
    fwd = make_forward(sim).sized_for([{}])
    sizing_s = time.perf_counter() - t0
    f = jax.jit(lambda fw: fw().perforation_radius)
    t0 = time.perf_counter()
    jax.block_until_ready(f(fwd))
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    r_fwd = float(jax.block_until_ready(f(fwd)))
    fwd_s = time.perf_counter() - t0
    fwd_ms = 1e3 * fwd_s / fwd.steps
    fast = fwd.config.capacities.contact_fast
    same_ms, same_r, same_builds = run_ms(args.scene, sets + [f"contact.fast={fast}"]) if fast else (auto_ms, auto_r,
                                                                                                   auto_builds)
    print(f"pdjax run, contact.fast auto:     {auto_ms:7.2f} ms/step, {auto_builds} builds, radius {1e3 * auto_r:.3f} mm")
    print(f"pdjax run, contact.fast {fast:<4d}:     {same_ms:7.2f} ms/step, {same_builds} builds, "
          f"radius {1e3 * same_r:.3f} mm")
    print(f"forward (sized, fast {fast}):       {fwd_ms:7.2f} ms/step, radius {1e3 * r_fwd:.3f} mm "
          f"(the forward's smooth metric)")
    print(f"forward / run, same search:       {fwd_ms / same_ms:7.3f}")
    print(f"sizing {sizing_s:.1f} s; forward: first call (compile + run) {first_s:.1f} s, second call {fwd_s:.1f} s; "
          f"sizing / first call {sizing_s / first_s:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
