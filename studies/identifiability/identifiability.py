"""What do perforation radii at several speeds say about (s00, alpha)?  A map over a grid.

The sharp model (LAMMPS semantics) on the plate-impact scene, all grid points and speeds in one
compiled call (`pdjax.forward.Forward.map`), float64, the metric after `hole_steps` at the slowest speed.
Prints, per speed, the table of the perforation radius (mm) and of the back-face deflection (mm) over
the grid, then the misfit to the radii at the reference point (s00 = 0.00627, alpha = 0.25) in units of
a lattice column, which shows the valley of parameters the radii cannot tell apart.  Writes a PNG of
the maps.

    python studies/identifiability/identifiability.py                     # 5 x 5 grid, full plate (~7 min)
    python studies/identifiability/identifiability.py --n 3 --reduced     # quick look
"""

from __future__ import annotations

import argparse
import math
import time

import jax.numpy as jnp
import numpy as np

import pdjax
from pdjax.forward import hole_steps, make_forward
from pdjax.smooth_metrics import Temperatures

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

SPEEDS = (200.0, 300.0, 400.0)
REF = {"s00": 0.00627, "alpha": 0.25}


def radius_map(over, s00s, alphas, speeds, steps, model="sharp"):
    """[len(s00s), len(alphas), len(speeds)] radii and deflections (m), in one Forward.map call."""
    extra = ["material.alpha=0.25"] + (["damage.model=smooth"] if model == "smooth" else [])
    sim = pdjax.setup(pdjax.load_scene("plate-impact", over + extra))
    temps = Temperatures(0.0, 0.0, 0.0) if model == "sharp" else None
    fwd = make_forward(sim, steps=steps, damage=model, temperatures=temps)
    S, A, V = np.meshgrid(s00s, alphas, speeds, indexing="ij")
    batch = {"s00": jnp.asarray(S.ravel()), "alpha": jnp.asarray(A.ravel()), "speed": jnp.asarray(V.ravel())}
    # size the contact list on the corners of the grid at every speed (debris grows with speed and 1/s00)
    corners = [{"s00": s, "alpha": a, "speed": v} for s in (s00s[0], s00s[-1]) for a in (alphas[0], alphas[-1])
               for v in speeds]
    fwd = fwd.sized_for(corners)
    out = fwd.check(fwd.map(batch))
    shape = S.shape
    return np.asarray(out.perforation_radius).reshape(shape), np.asarray(out.back_face_deflection).reshape(shape)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5, help="grid points per parameter")
    ap.add_argument("--s00", default="0.7,1.3", help="range of s00 / 0.00627")
    ap.add_argument("--alpha", default="0.0,0.5", help="range of alpha")
    ap.add_argument("--reduced", action="store_true", help="plate r 6 mm, clamped beyond 5 mm")
    ap.add_argument("--model", default="sharp", choices=["sharp", "smooth"])
    ap.add_argument("--plot", default="identifiability.png")
    args = ap.parse_args(argv)
    over = ["target.radius=0.006", "clamp.0.radius=0.005"] if args.reduced else []
    lo, hi = (float(x) for x in args.s00.split(","))
    s00s = REF["s00"] * np.linspace(lo, hi, args.n)
    lo, hi = (float(x) for x in args.alpha.split(","))
    alphas = np.linspace(lo, hi, args.n)
    steps = hole_steps(pdjax.load_scene("plate-impact", over), min(SPEEDS))
    t0 = time.perf_counter()
    r, d = radius_map(over, s00s, alphas, SPEEDS, steps, args.model)
    wall = time.perf_counter() - t0
    print(f"{args.model} model, plate-impact{' (reduced)' if args.reduced else ''}, float64, {steps} steps, "
          f"{r.size} runs in one call: {wall:.1f} s")
    for k, v in enumerate(SPEEDS):
        for name, m in (("perforation radius", r), ("back-face deflection", d)):
            print(f"\n{name} (mm) at {v:g} m/s; rows s00, columns alpha")
            print("| s00 \\ alpha | " + " | ".join(f"{a:.3g}" for a in alphas) + " |")
            print("|---" * (len(alphas) + 1) + "|")
            for i, s in enumerate(s00s):
                print(f"| {s:.5f} | " + " | ".join(f"{1e3 * m[i, j, k]:.4f}" for j in range(len(alphas))) + " |")
    # misfit to the reference point's radii, in lattice columns: a^2 / (2 pi r) per column
    a = 5e-4
    ref = radius_map(over, np.array([REF["s00"]]), np.array([REF["alpha"]]), SPEEDS, steps, args.model)[0][0, 0]
    col = a * a / (2 * math.pi * ref)
    mis = np.sqrt(np.mean(((r - ref) / col) ** 2, axis=2))
    print(f"\nrms misfit to the radii at s00 = {REF['s00']}, alpha = {REF['alpha']} "
          f"({', '.join(f'{1e3 * x:.4f}' for x in ref)} mm), in lattice columns; rows s00, columns alpha")
    print("| s00 \\ alpha | " + " | ".join(f"{a_:.3g}" for a_ in alphas) + " |")
    print("|---" * (len(alphas) + 1) + "|")
    for i, s in enumerate(s00s):
        print(f"| {s:.5f} | " + " | ".join(f"{mis[i, j]:.1f}" for j in range(len(alphas))) + " |")
    _plot(args.plot, s00s, alphas, r, d, mis)
    print(f"\nplot: {args.plot}")


def _plot(path, s00s, alphas, r, d, mis):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(SPEEDS) + 1, figsize=(4 * (len(SPEEDS) + 1), 6.6))
    ext = [alphas[0], alphas[-1], s00s[0] * 1e3, s00s[-1] * 1e3]
    for k, v in enumerate(SPEEDS):
        for row, (m, name) in enumerate(((r, "radius"), (d, "deflection"))):
            ax = axes[row, k]
            im = ax.imshow(1e3 * m[:, :, k], origin="lower", aspect="auto", extent=ext)
            fig.colorbar(im, ax=ax, label=f"{name} (mm)")
            ax.set(title=f"{name}, {v:g} m/s", xlabel="alpha", ylabel="s00 (1e-3)")
    ax = axes[0, -1]
    im = ax.imshow(mis, origin="lower", aspect="auto", extent=ext, cmap="magma_r")
    fig.colorbar(im, ax=ax, label="rms misfit (lattice columns)")
    ax.plot([REF["alpha"]], [REF["s00"] * 1e3], "c*", ms=12)
    ax.set(title="misfit to the reference radii", xlabel="alpha", ylabel="s00 (1e-3)")
    axes[1, -1].axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
