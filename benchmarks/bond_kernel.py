"""The bond family's kernel alone: the compiled one against the JAX one, and both against memory bandwidth.

    python benchmarks/bond_kernel.py                       # calibration scene, float64 and float32
    python benchmarks/bond_kernel.py --scene lammps-example --at 200 --steps 100

Runs the scene with the JAX kernel to step ``--at`` (bonds broken, debris in contact), then times
``--steps`` force calls of the bond family (`integrator.family_forces`: PMB forces, the family's contact,
breaking and Eq. 8) under one `lax.scan`, for each kernel, best of ``--repeat``.  Prints ms per call, ns
per [N, M] slot, bond updates per second (bond ends per second) and the ratio JAX / compiled.

The floor: the compiled kernel streams about ``bytes_per_slot`` bytes per slot (the partner index, the
reference length in LAMMPS's arithmetic, the breakage state in and out); the machine's memory bandwidth
is measured in the same run (a NumPy copy of 400 MB, read and write), and the time to move those bytes
once is printed beside the kernel's.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import pdjax
from pdjax import integrator
from pdjax.runner import Runner

pdjax.enable_x64()

CALIBRATION = ["material.alpha=0.25", "indenter.velocity=[0,-200,0]"]


def bandwidth() -> float:
    """Bytes per second of a NumPy copy (read + write), best of 5."""
    a = np.ones(50_000_000)
    b = np.empty_like(a)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        np.copyto(b, a)
        best = min(best, time.perf_counter() - t0)
    return 2 * a.nbytes / best


def stream_bytes(cfg, model, bonds) -> int:
    """What the compiled kernel reads and writes per call, slot arrays only (node arrays stay in cache)."""
    fam = model.family
    n, m = fam.nbr.shape
    item = jnp.dtype(cfg.dtype).itemsize
    per_slot = 4 + (item if cfg.absolute_positions else 0)  # partner index; LAMMPS's r0 [N, M]
    per_slot += {"SharpBonds": 2, "SmoothBonds": 2 * item + 1}.get(type(bonds).__name__, 1)  # state in/out, mask
    return n * m * per_slot


def time_family(cfg, model, p, state, steps: int, repeat: int) -> float:
    family = integrator.family_forces(cfg)

    @jax.jit
    def run(u, bonds, step):
        def body(carry, _):
            u, bonds, step = carry
            f, bonds = family(model, p, u, bonds, step)
            return (u + 1e-30 * f, bonds, step + 1), None  # the force is used: nothing is left out
        return jax.lax.scan(body, (u, bonds, step), None, length=steps)[0]

    args = (state.u, state.bonds, state.step + 1)
    jax.block_until_ready(run(*args))
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(run(*args))
        best = min(best, time.perf_counter() - t0)
    return best / steps


def case(scene: str, sets: list[str], dtype: str, at: int, steps: int, repeat: int, bw: float) -> None:
    sim = pdjax.setup(pdjax.load_scene(scene, sets + [f"run.dtype={dtype}", "run.bond_kernel=jax"]))
    runner = Runner(sim.model, sim.config, sim.params, sim.initial_velocities, n_nodes=sim.n_nodes)
    state = runner.advance(runner.start(), at)
    cfg, model, p = runner.config, sim.model, sim.params
    n, m = model.family.nbr.shape
    ends = sim.n_bond_ends
    print(f"{scene} {' '.join(sets)} {dtype}: {n} nodes x {m} slots, {ends} bond ends, from step {at}, "
          f"{steps} calls per scan, best of {repeat}")
    ms = {}
    for kernel in ("jax", "compiled"):
        sec = time_family(cfg.replace(bond_kernel=kernel), model, p, state, steps, repeat)
        ms[kernel] = 1e3 * sec
        print(f"  {kernel:9s} {ms[kernel]:7.3f} ms/call  {1e9 * sec / (n * m):6.2f} ns/slot  "
              f"{ends / sec:.3g} bond updates/s", flush=True)
    floor = stream_bytes(cfg, model, state.bonds) / bw
    print(f"  JAX / compiled {ms['jax'] / ms['compiled']:.2f}x; the compiled kernel streams "
          f"{stream_bytes(cfg, model, state.bonds) / 1e6:.1f} MB per call, {1e3 * floor:.3f} ms at "
          f"{bw / 1e9:.1f} GB/s (the compiled kernel at {floor * 1e3 / ms['compiled']:.0%} of that bound)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="plate-impact")
    ap.add_argument("--set", action="append", default=None, dest="sets",
                    help="scene overrides (default for plate-impact: alpha 0.25 at 200 m/s)")
    ap.add_argument("--dtype", action="append", choices=["float64", "float32"], default=None)
    ap.add_argument("--at", type=int, default=300, help="step to start timing from")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    from pdjax import native

    if not native.available():
        print(f"the compiled kernel is not available: {native.load()}")
        return 1
    sets = args.sets if args.sets is not None else (CALIBRATION if args.scene == "plate-impact" else [])
    bw = bandwidth()
    print(f"memory bandwidth (NumPy copy, read + write): {bw / 1e9:.1f} GB/s")
    for dtype in args.dtype or ["float64", "float32"]:
        case(args.scene, sets, dtype, args.at, args.steps, args.repeat, bw)
    return 0


if __name__ == "__main__":
    sys.exit(main())
