"""Gradient norm of the smooth perforation radius against the number of steps (issue 4, section 4).

For each damage width w and each horizon (number of steps): the reverse-mode gradient of r_hole with
respect to (s00, alpha), scaled to relative sensitivities (s00 dr/ds00 and dr/dalpha, in mm), exact
("full") and with breaking differentiated at a frozen stretch ("frozen", see pdjax.forward); a central
finite difference of the same smooth model over a step of 1e-5 (where the exact gradient stops
matching it, it no longer describes the function) and a secant over +-5 % of s00 and +-0.05 in alpha
(the slope an optimiser taking such steps sees).  float64.

    python studies/smooth-gradients/gradient_horizon.py                      # reduced plate (r 4 mm), fast
    python studies/smooth-gradients/gradient_horizon.py --full --widths 0.1  # the plate-impact scene itself
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import pdjax
from pdjax.forward import make_forward

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

REDUCED = ["target.radius=0.004", "clamp.0.radius=0.003"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", action="store_true", help="the full plate-impact scene (6285 nodes)")
    ap.add_argument("--widths", type=float, nargs="+", default=[0.3, 0.1, 0.03])
    ap.add_argument("--steps", type=int, nargs="+", default=None)
    ap.add_argument("--alpha", type=float, default=0.25)
    ap.add_argument("--speed", type=float, default=300.0)
    args = ap.parse_args()
    steps_list = args.steps or ([100, 150, 200, 300, 400, 600, 800] if args.full else [40, 60, 80, 100, 120, 160, 200])
    over = [] if args.full else REDUCED
    print(f"scene plate-impact{' (reduced: r 4 mm, clamp 3 mm)' if not args.full else ''}, {args.speed:g} m/s, "
          f"alpha {args.alpha}, float64")
    print("columns: s00 dr/ds00 (full, frozen, FD 1e-5, secant 5 %) | dr/dalpha (full, frozen, FD 1e-5, secant 0.05), "
          "all in mm; |full|, |frozen|: norms of the two gradients")
    print(f"{'w':>5s} {'steps':>5s} {'r mm':>7s} | {'full':>9s} {'frozen':>9s} {'FD':>9s} {'secant':>9s} | "
          f"{'full':>9s} {'frozen':>9s} {'FD':>9s} {'secant':>9s} | {'|full|':>9s} {'|frozen|':>9s}")
    for w in args.widths:
        scene = pdjax.load_scene("plate-impact", over + ["damage.model=smooth", f"damage.width={w}",
                                                          f"material.alpha={args.alpha}", f"run.steps={max(steps_list)}"])
        sim = pdjax.setup(scene)
        probe = [{"speed": args.speed, "s00": s * scene.material.s00, "alpha": args.alpha + da}
                 for s, da in ((0.95, 0.0), (1.0, 0.0), (1.05, 0.0), (1.0, -0.05), (1.0, 0.05))]
        base = make_forward(sim, alpha=True).sized_for(probe)
        s00 = scene.material.s00
        for n in steps_list:
            grads = {}
            for mode in ("full", "frozen"):
                cfg = dataclasses.replace(base.config, damage_gradient=mode)
                fwd = base.replace(steps=n, chunk=max(1, int(round(n**0.5))), config=cfg)
                f = jax.jit(lambda s, a, fw=fwd: fw({"s00": s, "alpha": a, "speed": args.speed}).perforation_radius)
                r, g = jax.jit(jax.value_and_grad(f, argnums=(0, 1)))(jnp.asarray(s00), jnp.asarray(args.alpha))
                grads[mode] = np.array([s00 * float(g[0]), float(g[1])]) * 1e3
            a = args.alpha
            fd = lambda ds, da: 1e3 * float(f(s00 + ds, a + da) - f(s00 - ds, a - da)) / 2.0
            fd_s, fd_a = fd(1e-5 * s00, 0.0) / 1e-5, fd(0.0, 1e-5) / 1e-5
            sec_s, sec_a = fd(0.05 * s00, 0.0) / 0.05, fd(0.0, 0.05) / 0.05
            gf, gz = grads["full"], grads["frozen"]
            print(f"{w:5g} {n:5d} {1e3 * float(r):7.4f} | {gf[0]:9.4g} {gz[0]:9.4g} {fd_s:9.4g} {sec_s:9.4g} | "
                  f"{gf[1]:9.4g} {gz[1]:9.4g} {fd_a:9.4g} {sec_a:9.4g} | {np.linalg.norm(gf):9.4g} "
                  f"{np.linalg.norm(gz):9.4g}", flush=True)


if __name__ == "__main__":
    main()
