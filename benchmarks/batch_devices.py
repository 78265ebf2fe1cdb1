"""A batch of runs on one device against the same batch split over several (issue 12, item 1).

    python benchmarks/batch_devices.py                         # 2 forced CPU devices, 8 members
    python benchmarks/batch_devices.py --devices 2 --members 4 --steps 200 --set target.radius=0.006

On a CPU the devices are forced host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=N``,
set here before JAX starts), which share the machine's cores: what a split buys there is the
parallelism that one device's program leaves unused.  On a machine with several accelerators the
same script splits over them (``--devices`` of the default backend).  Both layouts run in this one
process on the same batch (the plate-impact scene, sharp damage, alpha 0.25, speeds spread over
200-400 m/s), compiled first and then timed; the results must agree bit for bit, which is checked.
"""

from __future__ import annotations

import argparse
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--members", type=int, default=8)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--set", action="append", default=[], help="scene override (as pdjax run --set)")
    ap.add_argument("--vectorize", action="store_true", help="members side by side (vmap) on each device")
    args = ap.parse_args(argv)
    from pdjax.devices import first_devices

    devices = first_devices(args.devices)
    import jax
    import jax.numpy as jnp
    import numpy as np

    import pdjax
    from pdjax.forward import make_forward

    pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off
    sim = pdjax.setup(pdjax.load_scene("plate-impact", ["material.alpha=0.25"] + args.set))
    speeds = np.linspace(200.0, 400.0, args.members)
    one = make_forward(sim, steps=args.steps, damage="sharp", devices=None)
    one = one.sized_for([{"speed": float(v)} for v in speeds])
    split = one.on(devices)
    batch = {"speed": jnp.asarray(speeds)}
    print(f"plate-impact ({sim.n_nodes} nodes), {args.members} members x {args.steps} steps, sharp, float64; "
          f"{jax.devices()[0].platform}, lax.map" + (" / vmap" if args.vectorize else ""), flush=True)
    times, outs = {}, {}
    for label, f in (("1 device", one), (f"{args.devices} devices", split)):
        t0 = time.perf_counter()
        jax.block_until_ready(f.map(batch, vectorize=args.vectorize))
        first = time.perf_counter() - t0
        t1 = time.perf_counter()
        outs[label] = jax.block_until_ready(f.map(batch, vectorize=args.vectorize))
        times[label] = time.perf_counter() - t1
        per = 1e3 * times[label] / (args.members * args.steps)
        print(f"{label}: {times[label]:.2f} s ({per:.2f} ms per member-step; first call with compilation "
              f"{first:.1f} s)", flush=True)
    a, b = outs.values()
    same = all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b))
    ratio = times["1 device"] / times[f"{args.devices} devices"]
    print(f"ratio 1 device / {args.devices} devices: {ratio:.2f}x; results equal bit for bit: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
