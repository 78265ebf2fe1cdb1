"""jax-md's neighbour list against pdjax's own contact list, on the plate-impact scene, float64.

    python benchmarks/jaxmd_neighbor.py [--repeats 20] [--steps 300]

Times (median of ``--repeats`` after a warm-up, each one block_until_ready):
- pdjax: ``pdjax.integrator.build_contact_list(model, config, u)`` (jitted; the list the contact term
  uses: pairs within RANGE + skin lattice spacings that are outside the bond family, for the nodes that
  moved, in fixed-size arrays of ``config.capacities.contact_rows`` rows), and once more with every node a row
  (contact_rows = N, the plate shifted by one spacing so that every node counts as moved): its worst case;
- jax-md: ``jax_md.partition.neighbor_list`` (cell list, format Dense, ``space.free()``) with r_cutoff
  ``pdjax.terms.contact.RANGE * spacing`` and dr_threshold 0.5 spacing (the scene's contact skin):
  ``allocate`` (sizes the list on the host), ``update`` that rebuilds (some node moved more than half
  the skin) and ``update`` that only checks; once as it is (every pair within reach, bonded ones too)
  and once with a ``custom_mask_function`` dropping pairs closer than the horizon in the reference
  configuration, which is the list pdjax needs;
- the bond family, once per scene: ``pdjax.bonds.build_family`` (NumPy) against jax-md's ``allocate``
  with r_cutoff = the horizon.
Both at u = 0 and at the displacements of the scene after ``--steps`` steps.  Needs jax-md, which
pdjax does not depend on (docs/architecture.md, "Why not jax-md"; the results in
studies/jaxmd-neighbor/README.md): ``pip install jax-md``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import pdjax
from pdjax import integrator
from pdjax.bonds import build_family
from pdjax.terms import contact

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off


def median_s(fn, repeats: int) -> float:
    jax.block_until_ready(fn())  # warm-up: compiles
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def jaxmd_lists(x0: np.ndarray, spacing: float, horizon: float):
    """(neighbor_fn as it is, neighbor_fn without the bond family, shift, box) for positions [N, 3]."""
    from jax_md import partition, space

    displacement, _ = space.free()
    lo = x0.min(axis=0) - 4 * spacing  # the cell list wants positions in [0, box): room to move
    box = jnp.asarray(x0.max(axis=0) - lo + 4 * spacing)
    ref = jnp.asarray(x0 - lo)
    n = len(x0)

    def outside_family(idx):  # jax-md's hook on the Dense [N, M] index array: padding is N
        j = jnp.minimum(idx, n - 1)
        d2 = jnp.sum((ref[:, None, :] - ref[j]) ** 2, axis=-1)
        return jnp.where((idx < n) & (d2 > horizon * horizon), idx, n)

    kw = dict(r_cutoff=contact.RANGE * spacing, dr_threshold=0.5 * spacing,
              format=partition.NeighborListFormat.Dense)
    plain = partition.neighbor_list(displacement, box, **kw)
    masked = partition.neighbor_list(displacement, box, custom_mask_function=outside_family, **kw)
    return plain, masked, lo, box


def case(label: str, sim, u, repeats: int) -> dict:
    model, config = sim.model, sim.config
    a = float(model.spacing)
    out = {}
    build = lambda: integrator.build_contact_list(model, config, u)
    out["pdjax build_contact_list"] = median_s(build, repeats)
    lst = build()
    out["pdjax pairs"] = int(sum(int(jnp.sum(p.valid)) for p in lst.parts))
    out["pdjax rows (contact_rows)"] = config.capacities.contact_rows
    # pdjax's worst case, jax-md's every case: every node a row (all moved: the plate shifted one spacing)
    every = config.replace(contact_rows=model.x0.shape[1])
    shifted = u + jnp.zeros_like(u).at[0].set(model.spacing)
    out["pdjax build, every node a row"] = median_s(lambda: integrator.build_contact_list(model, every, shifted),
                                                    repeats)

    x0 = np.asarray(sim.reference_positions, np.float64)
    plain, masked, lo, _ = jaxmd_lists(x0, a, float(model.horizon))
    pos = jnp.asarray(x0 - lo) + jnp.asarray(u)[:, : len(x0)].T  # [N, 3]: jax-md's layout
    kick = pos.at[0, 0].add(a)  # one node moved past half the skin: update rebuilds
    for name, fn in (("jax-md", plain), ("jax-md, bond family masked", masked)):
        nbrs = fn.allocate(pos)
        out[f"{name} allocate"] = median_s(lambda: fn.allocate(pos).idx, max(3, repeats // 4))
        update = jax.jit(fn.update)
        out[f"{name} update, rebuild"] = median_s(lambda: update(kick, nbrs).idx, repeats)
        out[f"{name} update, check only"] = median_s(lambda: update(pos, nbrs).idx, repeats)
        new = update(kick, nbrs)
        idx = np.asarray(new.idx)
        out[f"{name} pairs"] = int(np.sum(idx < len(x0))) // 2  # Dense: each pair in both rows
        out[f"{name} overflow"] = bool(new.did_buffer_overflow)
        out[f"{name} capacity"] = list(idx.shape)
    print(f"\n{label}: {len(x0)} nodes, contact reach {contact.RANGE} + 0.5 spacings = "
          f"{(contact.RANGE + 0.5) * a * 1e3:.4g} mm, float64, {jax.devices()[0]}")
    for k, v in out.items():
        print(f"  {k:45s} {v * 1e3:9.3f} ms" if isinstance(v, float) else f"  {k:45s} {v}")
    ref, worst = out["pdjax build_contact_list"], out["pdjax build, every node a row"]
    for name in ("jax-md", "jax-md, bond family masked"):
        print(f"  ratio {name} update (rebuild) / pdjax build: {out[f'{name} update, rebuild'] / ref:.1f} "
              f"(/ every node a row: {out[f'{name} update, rebuild'] / worst:.1f}); "
              f"allocate / pdjax build: {out[f'{name} allocate'] / ref:.1f}")
    return out


def family_case(sim, repeats: int) -> None:
    from jax_md import partition, space

    x0 = np.asarray(sim.reference_positions, np.float64)
    a, horizon = float(sim.model.spacing), float(sim.model.horizon)
    vol = np.full(len(x0), sim.scene.node_volume)
    t_np = median_s(lambda: build_family(x0, vol, horizon, a).mask, max(3, repeats // 4))
    displacement, _ = space.free()
    lo = x0.min(axis=0) - a
    fn = partition.neighbor_list(displacement, jnp.asarray(x0.max(axis=0) - lo + a), r_cutoff=horizon,
                                 format=partition.NeighborListFormat.Dense)
    pos = jnp.asarray(x0 - lo)
    t_md = median_s(lambda: fn.allocate(pos).idx, max(3, repeats // 4))
    print(f"\nbond family (horizon {horizon * 1e3:.4g} mm), once per scene: pdjax.bonds.build_family (NumPy) "
          f"{t_np * 1e3:.1f} ms, jax-md allocate {t_md * 1e3:.1f} ms (ratio {t_md / t_np:.2f}); "
          f"slots per node: pdjax {build_family(x0, vol, horizon, a).mask.shape[-1]}, "
          f"jax-md {fn.allocate(pos).idx.shape[1]}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--steps", type=int, default=300, help="steps run for the displaced case (0: skip it)")
    args = ap.parse_args(argv)
    from importlib.metadata import version

    try:
        import jax_md  # noqa: F401
    except ImportError:
        raise SystemExit("jax-md is not a pdjax dependency; install it for this comparison: pip install jax-md")

    print(f"jax {jax.__version__}, jax-md {version('jax-md')}, {jax.devices()[0].device_kind}")
    sim = pdjax.setup(pdjax.load_scene("plate-impact"))
    case("plate-impact at u = 0", sim, jnp.zeros_like(sim.model.x0), args.repeats)
    if args.steps:
        moved = pdjax.setup(pdjax.load_scene("plate-impact", [f"run.steps={args.steps}",
                                                              f"run.output_every={args.steps}"]))
        res = pdjax.run(moved, progress=False, log=None)
        case(f"plate-impact after {args.steps} steps", moved, res.state.u, args.repeats)
    family_case(sim, args.repeats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
