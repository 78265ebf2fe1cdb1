"""Large-scale trend of the smooth perforation radius (issue 4, section 4).

r_hole at 9 values of s00 over +-20 % and at 9 values of alpha over +-0.1 (each set one vmapped
call), and the least-squares slope of each, to compare with the gradients printed by
studies/smooth-gradients/gradient_horizon.py.  Smooth damage w = 0.1, alpha = 0.25, 300 m/s, float64.

    python studies/smooth-gradients/gradient_trend.py --steps 211 --full  # plate-impact at hole_steps (8 min here)
    python studies/smooth-gradients/gradient_trend.py --steps 100         # the reduced plate
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import pdjax
from pdjax.forward import make_forward

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

S00, ALPHA = 0.00627, 0.25


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=211)
    ap.add_argument("--full", action="store_true", help="the full plate-impact scene (default: r 4 mm plate)")
    args = ap.parse_args()
    over = [] if args.full else ["target.radius=0.004", "clamp.0.radius=0.003"]
    scene = pdjax.load_scene("plate-impact", over + ["damage.model=smooth", "damage.width=0.1",
                                                      f"material.alpha={ALPHA}", f"run.steps={args.steps}"])
    rel = np.linspace(0.8, 1.2, 9)
    alphas = np.linspace(ALPHA - 0.1, ALPHA + 0.1, 9)
    probe = [{"s00": S00 * r} for r in rel] + [{"alpha": a} for a in alphas]
    fwd = make_forward(pdjax.setup(scene), alpha=True).sized_for(probe)
    run = jax.jit(jax.vmap(lambda s, a: fwd({"s00": s, "alpha": a})))
    radius = lambda s, a: 1e3 * np.asarray(fwd.check(run(s, a)).perforation_radius)
    r_s = radius(jnp.asarray(S00 * rel), jnp.full(9, ALPHA))
    r_a = radius(jnp.full(9, S00), jnp.asarray(alphas))
    print(f"{args.steps} steps, {'plate-impact' if args.full else 'reduced plate'}; r_hole in mm")
    print("s00 / 0.00627:", " ".join(f"{x:7.3f}" for x in rel))
    print("r_hole       :", " ".join(f"{x:7.3f}" for x in r_s), f"  slope s00 dr/ds00 = {np.polyfit(rel, r_s, 1)[0]:.3f}")
    print("alpha        :", " ".join(f"{x:7.3f}" for x in alphas))
    print("r_hole       :", " ".join(f"{x:7.3f}" for x in r_a), f"  slope dr/dalpha = {np.polyfit(alphas, r_a, 1)[0]:.3f}")


if __name__ == "__main__":
    main()
