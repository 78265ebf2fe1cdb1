"""Cost of a reverse-mode gradient through the whole run (issue 4, section 4).

The plate-impact scene, smooth damage (w = 0.1), alpha = 0.25 compiled in, float64: the gradient of
the smooth perforation radius w.r.t. (s00, alpha) against the forward run alone, for each
checkpointing scheme.  Every case runs in its own process, so its peak resident memory (ru_maxrss) is
its own; XLA's own estimate of the temporary buffers of the compiled program is printed beside it.
Times are of the second call (compiled), in the same process as the forward they are divided by.

    python benchmarks/gradient_cost.py                 # 800 steps, nested and chunk-only checkpoints
    python benchmarks/gradient_cost.py --steps 200 400 800
    python benchmarks/gradient_cost.py --steps 400 --remat nested --kernels auto jax   # against the JAX kernels
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def case(steps: int, remat: str, chunk: int | None, kernels: str = "auto") -> dict:
    import jax
    import jax.numpy as jnp

    import pdjax
    from pdjax.forward import make_forward

    pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off
    scene = pdjax.load_scene("plate-impact", ["damage.model=smooth", "damage.width=0.1", "material.alpha=0.25",
                                              f"run.steps={steps}", f"run.bond_kernel={kernels}",
                                              f"run.contact_kernel={kernels}"])
    sim = pdjax.setup(scene)
    fwd = make_forward(sim, remat=remat, chunk=chunk).sized_for([{}])
    th = {"s00": jnp.asarray(0.00627), "alpha": jnp.asarray(0.25)}
    f = jax.jit(lambda t: fwd(t).perforation_radius)
    vg = jax.jit(jax.value_and_grad(lambda t: fwd(t).perforation_radius))
    out = {"steps": steps, "remat": remat, "chunk": fwd.chunk, "nodes": sim.n_nodes, "kernels": sim.config.bond_kernel}
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    jax.block_until_ready(f(th))
    t0 = time.perf_counter()
    r = jax.block_until_ready(f(th))
    out["forward_s"] = time.perf_counter() - t0
    rss_f = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    comp = vg.lower(th).compile()
    mem = comp.memory_analysis()
    out["xla_temp_gb"] = getattr(mem, "temp_size_in_bytes", float("nan")) / 1e9
    jax.block_until_ready(comp(th))
    t0 = time.perf_counter()
    r2, g = jax.block_until_ready(comp(th))
    out["grad_s"] = time.perf_counter() - t0
    out["rss_setup_gb"], out["rss_forward_gb"] = rss0 / 1e6, rss_f / 1e6
    out["rss_grad_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    out["radius_mm"] = 1e3 * float(r)
    out["grad"] = {k: float(v) for k, v in g.items()}
    # the value from the gradient program vs the forward program: equal up to round-off, which
    # fracture amplifies over a long run
    out["value_rel_diff"] = abs(float(r2) - float(r)) / max(abs(float(r)), 1e-300)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, nargs="+", default=[800])
    ap.add_argument("--remat", nargs="+", default=["nested", "chunk"])
    ap.add_argument("--chunk", type=int, default=None, help="steps per checkpointed chunk (default ~sqrt(steps))")
    ap.add_argument("--kernels", nargs="+", default=["auto"], choices=["auto", "compiled", "jax"],
                    help="run.bond_kernel and run.contact_kernel of each row (auto: compiled where built; "
                         "jax: the JAX kernels and their JAX derivatives, the baseline)")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        print(json.dumps(case(*json.loads(args.case))))
        return
    print("plate-impact, smooth damage w = 0.1, alpha = 0.25, float64, gradient of r_hole w.r.t. (s00, alpha)")
    print(f"{'kernels':>8s} {'steps':>5s} {'remat':>6s} {'chunk':>5s} {'fwd s':>7s} {'grad s':>7s} {'ratio':>6s} "
          f"{'RSS fwd GB':>10s} {'RSS grad GB':>11s} {'XLA temp GB':>11s} {'r mm':>7s} {'r rel diff':>10s}")
    for kernels, steps, remat in [(k, s, r) for k in args.kernels for s in args.steps for r in args.remat]:
        p = subprocess.run([sys.executable, __file__, "--case", json.dumps([steps, remat, args.chunk, kernels])],
                           capture_output=True, text=True)
        if p.returncode != 0:
            print(f"{kernels:>8s} {steps:5d} {remat:>6s} failed: {p.stderr.strip().splitlines()[-1] if p.stderr else p.returncode}")
            continue
        o = json.loads(p.stdout.strip().splitlines()[-1])
        print(f"{o['kernels']:>8s} {steps:5d} {remat:>6s} {o['chunk']:5d} {o['forward_s']:7.2f} {o['grad_s']:7.2f} "
              f"{o['grad_s'] / o['forward_s']:6.2f} {o['rss_forward_gb']:10.2f} {o['rss_grad_gb']:11.2f} "
              f"{o['xla_temp_gb']:11.2f} {o['radius_mm']:7.4f} {o['value_rel_diff']:10.2g}", flush=True)


if __name__ == "__main__":
    main()
