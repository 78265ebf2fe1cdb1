"""What the bond kernel would gain from a half-bond lattice layout (issue 10, what bounds the step).

    python studies/bond-layout/bond_layout.py  # calibration scene, float64 and float32
    python studies/bond-layout/bond_layout.py --scene lammps-example --set ...

pdjax stores each bond at both ends, in [N, M] rows padded to the full lattice stencil (M = 122 slots
for a 3-spacing horizon), and reads partners by a gather.  On a lattice every slot is a fixed offset,
so each bond can instead be stored once, for the 61 offsets of one half of the stencil, on the dense
grid of lattice cells: partners are then a shifted slice (no gather) and the reaction goes to the
partner's cell by a shifted update.  This script times, in one process and on the scene's own lattice:

- pdjax's kernel: bond geometry, PMB weights, sharp breaking and the s0 update of Eq. 8 (the
  displacement-form arithmetic), reduced to the force;
- the same physics on the half-bond grid;

each under a ``lax.scan`` of 20 steps, and checks that both give the same force, bonds and s0.
Prints ms/step, compile time and the ratio.  A benchmark of a layout, not of pdjax's step: contact,
the indenter and the integrator are left out of both.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import pdjax
from pdjax import material
from pdjax.terms import breakage, pmb

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off

STEPS = 20
DRIFT = 0.5 * 1e-14 / 2700.0
CALIBRATION = ["material.alpha=0.25", "indenter.velocity=[0,-200,0]"]


def family_kernel(model, k):
    """pdjax's bond family: (u [3, N], intact [N, M], s0 [N]) -> (force density, intact, s0)."""
    fam = model.family

    def kernel(u, intact, s0):
        geom = pmb.geometry(u, fam)
        s = pmb.stretch(geom, fam)
        f = pmb.force(geom, s, fam, intact, k.c)
        crit = breakage.threshold(s0, fam, k.s00)
        return f, breakage.break_bonds(intact, s, crit), breakage.update_s0(intact, s, k.s00, k.alpha)

    return kernel


class Grid:
    """The scene's nodes on their dense lattice grid, and the 61 offsets of half the stencil."""

    def __init__(self, model):
        fam, a = model.family, model.spacing
        x0 = np.asarray(model.x0, np.float64)
        cell = np.round((x0 - x0.min(axis=1, keepdims=True)) / a).astype(int)
        self.shape = tuple(int(v) for v in cell.max(axis=1) + 1)
        self.cell = tuple(cell)
        self.occupied = np.zeros(self.shape, bool)
        self.occupied[self.cell] = True
        if np.asarray(fam.xi).shape[1] != 1:
            raise SystemExit("the scene's family is not in lattice form (xi [3, 1, M]): no stencil to compare")
        offsets = np.round(np.asarray(fam.xi, np.float64)[:, 0, :] / a).astype(int).T  # [M, 3]
        self.slots = [m for m, o in enumerate(offsets) if tuple(o) > (0, 0, 0) and np.asarray(fam.mask)[:, m].any()]
        self.offsets = [tuple(int(v) for v in offsets[m]) for m in self.slots]
        # per offset: the grid box of the bond's first node i, and of its partner j = i + offset
        self.boxes = []
        for o in self.offsets:
            lo_i = tuple(max(0, -o[d]) for d in range(3))
            lo_j = tuple(max(0, o[d]) for d in range(3))
            size = tuple(self.shape[d] - abs(o[d]) for d in range(3))
            self.boxes.append((lo_i, lo_j, size))

    def to_grid(self, a: np.ndarray, fill=0.0) -> np.ndarray:
        """Node values [..., N] on the grid [..., nx, ny, nz]."""
        g = np.full(a.shape[:-1] + self.shape, fill, a.dtype)
        g[(...,) + self.cell] = a
        return g

    def bonds(self, intact: np.ndarray) -> list[np.ndarray]:
        """The half-stencil bonds of the intact [N, M] bonds, one grid box per offset."""
        out = []
        for m, (lo_i, _, size) in zip(self.slots, self.boxes):
            g = self.to_grid(np.asarray(intact)[:, m], False)
            out.append(g[tuple(slice(lo_i[d], lo_i[d] + size[d]) for d in range(3))])
        return out


def grid_kernel(grid: Grid, model, k):
    """The same physics on the half-bond grid: (u [3, nx, ny, nz], bonds, s0 grid) -> same."""
    fam = model.family
    r0 = [float(np.asarray(fam.r0)[0, m]) for m in grid.slots]
    vlam = [float(np.asarray(fam.vlam)[0, m]) for m in grid.slots]
    xi = [tuple(float(np.asarray(fam.xi)[d, 0, m]) for d in range(3)) for m in grid.slots]
    sl, up = jax.lax.dynamic_slice, jax.lax.dynamic_update_slice

    def kernel(u, bonds, s0):
        big = jnp.finfo(u.dtype).max
        f = jnp.zeros_like(u)
        s0_new = jnp.full_like(s0, -big)
        out = []
        for (lo_i, lo_j, size), it, rr, vl, x in zip(grid.boxes, bonds, r0, vlam, xi):
            ui, uj = sl(u, (0,) + lo_i, (3,) + size), sl(u, (0,) + lo_j, (3,) + size)
            dx = [x[d] + uj[d] - ui[d] for d in range(3)]
            r = jnp.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
            s = r * (1.0 / rr) - 1.0
            w = k.c * vl * s * it / r
            fd = jnp.stack([w * dx[d] for d in range(3)])
            f = up(f, sl(f, (0,) + lo_i, (3,) + size) + fd, (0,) + lo_i)
            f = up(f, sl(f, (0,) + lo_j, (3,) + size) - fd, (0,) + lo_j)
            out.append(it & ~(s > jnp.minimum(sl(s0, lo_i, size), sl(s0, lo_j, size))))
            v = jnp.where(it, k.s00 - k.alpha * s, -big)
            s0_new = up(s0_new, jnp.maximum(sl(s0_new, lo_i, size), v), lo_i)
            s0_new = up(s0_new, jnp.maximum(sl(s0_new, lo_j, size), v), lo_j)
        return f, out, jnp.where(s0_new == -big, big, s0_new)

    return kernel


def timed(kernel, *args):
    """(compile s, ms/step, last state) of STEPS steps of ``kernel`` under one scan."""

    def chunk(u, bonds, s0):
        def body(carry, _):
            u, bonds, s0 = carry
            f, bonds, s0 = kernel(u, bonds, s0)
            return (u + DRIFT * f, bonds, s0), None  # a step's drift at rest (dt^2 f / 2 rho, dt 1e-7)

        return jax.lax.scan(body, (u, bonds, s0), None, length=STEPS)[0]

    t0 = time.perf_counter()
    run = jax.jit(chunk).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(run(*args))
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(run(*args))
        best = min(best, time.perf_counter() - t0)
    return compile_s, 1e3 * best / STEPS, out


def case(scene: str, sets: list[str], dtype: str) -> None:
    sim = pdjax.setup(pdjax.load_scene(scene, sets + [f"run.dtype={dtype}"]))
    model = sim.model
    k = material.bond_coefficients(model, sim.params)
    grid = Grid(model)
    n, m = model.family.nbr.shape
    rng = np.random.default_rng(0)
    u = rng.normal(size=(3, n)) * 1e-6  # stretches of a few 1e-3: a few % of the bonds break
    s0 = np.full(n, float(k.s00), np.float64)
    intact = np.asarray(model.family.mask)
    dt = model.x0.dtype
    c_ref, ms_ref, (u_ref, i_ref, s0_ref) = timed(family_kernel(model, k), jnp.asarray(u, dt), jnp.asarray(intact),
                                                  jnp.asarray(s0, dt))
    c_grid, ms_grid, (u_grid, i_grid, s0_grid) = timed(grid_kernel(grid, model, k), jnp.asarray(grid.to_grid(u), dt),
                                                       [jnp.asarray(b) for b in grid.bonds(intact)],
                                                       jnp.asarray(grid.to_grid(s0, np.inf), dt))
    du = np.abs(np.asarray(u_grid)[(slice(None),) + grid.cell] - np.asarray(u_ref)).max()
    same_bonds = all((np.asarray(a) == b).all() for a, b in zip(i_grid, grid.bonds(np.asarray(i_ref))))
    ds0 = np.abs(np.asarray(s0_grid)[grid.cell] - np.asarray(s0_ref)).max()
    slots = sum(int(np.prod(size)) for _, _, size in grid.boxes)
    print(f"{scene} {dtype}: {n} nodes, [N, M] = [{n}, {m}] slots ({n * m}); grid {grid.shape}, "
          f"{len(grid.offsets)} half offsets, {slots} half-bond slots; broken after {STEPS} steps: "
          f"{int(intact.sum() - np.asarray(i_ref).sum())} bond ends")
    print(f"  pdjax [N, M] kernel   {ms_ref:8.3f} ms/step  (compile {c_ref:5.1f} s)")
    print(f"  half-bond grid        {ms_grid:8.3f} ms/step  (compile {c_grid:5.1f} s)")
    print(f"  ratio [N, M] / grid   {ms_ref / ms_grid:8.2f}x; after {STEPS} steps max |u diff| {du:.2e} m, "
          f"max |s0 diff| {ds0:.2e}, same bonds: {same_bonds}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="plate-impact")
    ap.add_argument("--set", action="append", default=None, dest="sets", help="scene overrides (default: the "
                    "calibration scene's alpha 0.25 at 200 m/s)")
    ap.add_argument("--dtype", action="append", choices=["float64", "float32"], default=None)
    args = ap.parse_args()
    print(f"{jax.default_backend()}, {jax.device_count()} device(s); {STEPS} steps per timing, best of 3")
    for dtype in args.dtype or ["float64", "float32"]:
        case(args.scene, CALIBRATION if args.sets is None else args.sets, dtype)
    return 0


if __name__ == "__main__":
    sys.exit(main())
