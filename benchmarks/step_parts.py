"""What each term costs per step of the calibration scene, mid-impact (issue 10, what bounds the step).

    python benchmarks/step_parts.py                   # float64 and float32
    python benchmarks/step_parts.py --dtype float32 --at 300 --steps 50

Runs the scene through `pdjax.runner.Runner` to step ``--at`` with the JAX contact list (debris flying,
the fast nodes' search on), then times one compiled chunk of ``--steps`` steps from that state with the full configuration
and with one term switched off at a time, each compiled apart (best of 3).  Prints ms/step, the
contact-list builds in the chunk, and each term's cost as the difference to the full step.  The
variants follow different trajectories after the first step, so their builds differ.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp

import pdjax
from pdjax import integrator
from pdjax.runner import Runner

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

CALIBRATION = ["material.alpha=0.25", "indenter.velocity=[0,-200,0]"]
VARIANTS = [
    ("all terms", {}),
    ("JAX bond kernel (run.bond_kernel = jax)", dict(bond_kernel="jax")),
    ("JAX contact list (run.contact_kernel = jax)", dict(contact_kernel="jax")),
    ("both JAX kernels", dict(bond_kernel="jax", contact_kernel="jax")),
    ("no contact", dict(contact=False)),
    ("no s0 history (alpha's Eq. 8)", dict(s0_history=False)),
    ("no breakage", dict(breakage=False, s0_history=False)),
    ("no indenter", dict(indenter=False)),
    ("displacement arithmetic", dict(absolute_positions=False)),
    ("bonds only", dict(contact=False, breakage=False, s0_history=False, indenter=False)),
]


def bonds_for(c, bonds):
    """The breakage state a variant carries: none without breakage, no s0 without its history."""
    if not (c.bonds and c.breakage):
        return None
    return bonds if c.s0_history else bonds._replace(s0=None)


def case(scene: str, sets: list[str], dtype: str, at: int, steps: int) -> None:
    sim = pdjax.setup(pdjax.load_scene(scene, sets + [f"run.dtype={dtype}"]))
    v0 = None if sim.v0 is None else jnp.asarray(sim.v0.T, sim.model.x0.dtype)
    # reach the state with the JAX contact list, so that its variant starts from a live list (fast nodes
    # switched on as in a run that keeps it); the compiled search keeps none
    runner = Runner(sim.model, sim.config.replace(contact_kernel="jax"), sim.params, v0, n_nodes=sim.n_nodes)
    state = runner.start()
    while int(state.step) < at:
        state = runner.advance(state, min(100, at - int(state.step)))
    cfg, model, p = runner.config.replace(contact_kernel=sim.config.contact_kernel), sim.model, sim.params
    print(f"{scene} {' '.join(sets)} {dtype}: from step {int(state.step)}, {steps} steps per chunk; contact list "
          f"{cfg.capacities.contact_rows} rows, {cfg.capacities.contact_fast} fast nodes")
    full = None
    for name, off in VARIANTS:
        c = cfg.replace(**off)
        if c.absolute_positions == cfg.absolute_positions and name == "displacement arithmetic":
            continue  # float32 runs in the displacement form already
        start = state._replace(bonds=bonds_for(c, state.bonds))
        chunk = integrator.make_chunk(c, steps).lower(start, model, p).compile()
        out = jax.block_until_ready(chunk(start, model, p))
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(chunk(start, model, p))
            best = min(best, time.perf_counter() - t0)
        ms = 1e3 * best / steps
        full = ms if full is None else full
        builds = int(out.contact.builds) - int(state.contact.builds) if c.contact else 0
        print(f"  {name:32s} {ms:8.3f} ms/step  ({full - ms:+7.3f} against all terms)  builds {builds}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="plate-impact")
    ap.add_argument("--set", action="append", default=None, dest="sets",
                    help="scene overrides (default: alpha 0.25 at 200 m/s)")
    ap.add_argument("--dtype", action="append", choices=["float64", "float32"], default=None)
    ap.add_argument("--at", type=int, default=300, help="step to start timing from")
    ap.add_argument("--steps", type=int, default=50)
    args = ap.parse_args()
    for dtype in args.dtype or ["float64", "float32"]:
        case(args.scene, CALIBRATION if args.sets is None else args.sets, dtype, args.at, args.steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
