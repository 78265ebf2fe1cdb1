"""One plate on one device against the same plate split over several (issue 12, item 2).

    python studies/devices/plate_devices.py  # plate-impact, alpha 0.25, 2 forced CPU devices
    python studies/devices/plate_devices.py --devices 2 --steps 200 --set lattice.spacing=0.00025

Both runs go through `pdjax.run` in this one process (compile time apart, chunks of ``--every``
steps); the split one must reproduce the single-device trajectory bit for bit, which is checked.
Then what the split communicates, read from its compiled chunk (XLA's SPMD partitioner chose it):
each collective of a step and of a contact-list rebuild, with its bytes, against what a halo
exchange would move instead (for each device, the distinct partners of its nodes' bonds that live
on another device; counted from the bond family).  Bond halos alone do not make a contact-capable
split: debris meets nodes anywhere, so the contact list needs every position, which is what the
all-gather gives.

Last, the measurement the choice rests on: the bond-only step (contact off, the displacement
arithmetic; bonds, sharp breaking with the s0 history, the indenter, clamps) split both ways and
timed in one process, pdjax's (XLA's partitioner, all-gathers) against a halo exchange written
with ``jax.shard_map``: the node order puts each block's bond partners in a contiguous index range
[lo - K, hi + K), so each device sends the K nodes at each end of its block to its neighbour
(``lax.ppermute``) and gathers from that range.  Both must give the one-device trajectory.

On a CPU the devices are forced host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=N``,
set here before JAX starts), which share the machine's cores: the ratio there is the split's
overhead, not a speed-up.  On several accelerators the same script splits over them.
"""

from __future__ import annotations

import argparse
import functools
import re
import sys
import time

COLLECTIVE = re.compile(r"= (\w+)\[([\d,]*)\][^ ]* (all-gather|all-reduce|collective-permute|all-to-all|"
                        r"reduce-scatter)\(")
BYTES = {"f64": 8, "s64": 8, "u64": 8, "f32": 4, "s32": 4, "u32": 4, "pred": 1, "f16": 2, "bf16": 2}


def collectives(hlo: str) -> list[tuple[str, int, bool]]:
    """(kind, bytes of the result, inside the contact list's rebuild branch) of each collective."""
    out = []
    for line in hlo.splitlines():
        m = COLLECTIVE.search(line)
        if not m:
            continue
        dims = [int(d) for d in m.group(2).split(",") if d]
        size = BYTES.get(m.group(1), 8)
        for d in dims:
            size *= d
        op = re.search(r'op_name="([^"]*)"', line)
        out.append((m.group(3), size, bool(op and "/cond/" in op.group(1))))
    return out


def halo_nodes(nbr, mask, devices: int) -> list[int]:
    """For each block of the node axis, the distinct bond partners held by other blocks."""
    import numpy as np

    total = nbr.shape[0]
    per = total // devices
    out = []
    for b in range(devices):
        lo, hi = b * per, (b + 1) * per
        j = nbr[lo:hi][mask[lo:hi]]
        out.append(int(np.unique(j[(j < lo) | (j >= hi)]).size))
    return out


def halo_step(sim, devices):
    """(chunk, K): the bond-only step over ``devices`` with a halo exchange (see the module doc),
    ``chunk((u, v, f, intact, s0, step), steps)`` with the node arrays split in blocks along the node
    axis, and K, the nodes each block receives from each neighbour."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, PartitionSpec as P

    from pdjax import material, partition
    from pdjax.terms import breakage, indenter, pmb

    d = len(devices)
    mesh = Mesh(np.array(devices), (partition.NODE_AXIS,))
    total = -(-sim.n_nodes // d) * d
    model = partition.pad_model(sim.model, total)
    per = total // d
    fam = model.family
    nbr, mask = np.asarray(fam.nbr), np.asarray(fam.mask)
    reach = int(np.max(np.abs(np.where(mask, nbr - np.arange(total)[:, None], 0))))
    if reach > per:
        raise SystemExit(f"a block of {per} nodes is thinner than the bonds' reach ({reach} nodes): fewer devices")
    lo = (np.arange(total) // per) * per
    local = jnp.asarray(np.where(mask, nbr - lo[:, None] + reach, reach + np.arange(total)[:, None] - lo[:, None]),
                        jnp.int32)  # index into [lo - K, hi + K); padding slots point at the node itself
    p, config = sim.params, sim.config
    k = material.bond_coefficients(model, p)
    tool = indenter.make(config.indenter_shape, config.indenter_axis, config.indenter_side)
    ax = partition.NODE_AXIS
    right = [(b, b + 1) for b in range(d - 1)]  # block b's tail goes to b + 1
    left = [(b + 1, b) for b in range(d - 1)]

    def extend(a):  # [..., L] -> [..., K + L + K], the neighbours' ends around this block
        lead = jax.lax.ppermute(a[..., -reach:], ax, right)
        tail = jax.lax.ppermute(a[..., :reach], ax, left)
        return jnp.concatenate([lead, a, tail], axis=-1)

    def forces(u, intact, s0, step, x0, free, fl):
        ext = extend(u)
        dx = jnp.stack([fl.xi[c] + ext[c][fl.nbr] - u[c][:, None] for c in range(3)])
        r = jnp.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2])
        geom = pmb.BondGeometry(dx=dx, r=r, inv_r=1.0 / r)
        st = pmb.stretch(geom, fl)
        w = pmb.weight(geom, st, fl, intact, k.c)
        crit = jnp.minimum(s0[:, None], extend(s0)[fl.nbr]) if config.s0_history else k.s00
        new = breakage.break_bonds(intact, st, crit)
        if config.s0_history:
            s0 = breakage.update_s0(intact, st, k.s00, k.alpha)
        f = pmb.pair_force(w, geom)
        fi = tool.force(x0 + u, indenter.center(step, p.dt, p.indenter_center, p.indenter_velocity), p)
        return (f + fi) * free, new, s0

    xi_spec = P(None, ax, None) if fam.xi.shape[1] == total else P()
    node, node2, rows = P(ax), P(None, ax), P(ax, None)

    def run(u, v, f, intact, s0, step, x0, free, nbr_l, mask_l, xi, steps):
        fl = fam._replace(nbr=nbr_l, mask=mask_l, xi=xi)  # this block's rows, partners in [lo - K, hi + K)
        half = 0.5 * p.dt / p.density

        def body(c, _):
            u, v, f, intact, s0, step = c
            v = v + half * f
            u = u + p.dt * v
            step = step + 1
            f, intact, s0 = forces(u, intact, s0, step, x0, free, fl)
            return (u, v + half * f, f, intact, s0, step), None

        return jax.lax.scan(body, (u, v, f, intact, s0, step), None, length=steps)[0]

    specs = (node2, node2, node2, rows, node, P(), node2, node, rows, rows, xi_spec)

    @functools.partial(jax.jit, static_argnames="steps")
    def chunk(state, steps):
        fn = jax.shard_map(lambda *a: run(*a, steps), mesh=mesh, in_specs=specs,
                           out_specs=(node2, node2, node2, rows, node, P()), check_vma=False)
        return fn(*state, *arrays)

    arrays = (model.x0, model.free, local, jnp.asarray(mask), fam.xi)
    return chunk, reach


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--every", type=int, default=100, help="steps per chunk (run.output_every)")
    ap.add_argument("--scene", default="plate-impact")
    ap.add_argument("--set", action="append", default=[], help="scene override (as pdjax run --set)")
    args = ap.parse_args(argv)
    from pdjax.devices import first_devices

    devices = first_devices(args.devices)
    import jax
    import numpy as np

    import pdjax
    from pdjax import partition, runner

    pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off
    sets = ["material.alpha=0.25", f"run.steps={args.steps}", f"run.output_every={args.every}"] + args.set
    sim = pdjax.setup(pdjax.load_scene(args.scene, sets))
    split = partition.split(sim, devices)
    nodes = split.config.parallel.nodes
    dev = jax.devices()[0].platform
    print(f"{args.scene} ({sim.n_nodes} nodes, {sim.n_bond_ends} bond ends), {args.steps} steps, sharp, "
          f"{sim.config.dtype}; {dev}: 1 device against {args.devices} ({nodes.total} nodes with padding)", flush=True)
    res = {}
    for label, s in (("1 device", sim), (f"{args.devices} devices", split)):
        pdjax.run(s, progress=False, log=None, limits=False)  # compiles every chunk this run needs
        res[label] = r = pdjax.run(s, progress=False, log=None, limits=False)
        print(f"{label}: {r.ms_per_step:.2f} ms/step ({r.contact_builds} contact-list builds, "
              f"{r.reallocations} reallocations)", flush=True)
    one, two = res.values()
    n = sim.n_nodes
    same = bool(np.array_equal(np.asarray(one.state.u), np.asarray(two.state.u)[:, :n]))
    print(f"ratio 1 device / {args.devices} devices: {one.ms_per_step / two.ms_per_step:.2f}x; "
          f"trajectories equal bit for bit: {same}")

    hlo = [c.as_text() for cfg, c in runner.compiled_chunks() if cfg.nodes is not None][-1]
    coll = collectives(hlo)
    itemsize = np.dtype(sim.config.dtype).itemsize
    for where, rebuild in (("every step", False), ("each contact-list rebuild, besides", True)):
        part = [c for c in coll if c[2] == rebuild]
        kinds = ", ".join(f"{sum(1 for c in part if c[0] == k)} {k}" for k in sorted({c[0] for c in part}))
        print(f"collectives {where}: {kinds or 'none'}; {sum(c[1] for c in part) / 1e3:.1f} kB of results")
    padded = partition.pad_model(sim.model, nodes.total).family
    halo = halo_nodes(np.asarray(padded.nbr), np.asarray(padded.mask), args.devices)
    gathered = nodes.total - nodes.total // args.devices
    print(f"positions a device receives per step: all-gather {gathered} nodes ({3 * gathered * itemsize / 1e3:.1f} kB); "
          f"a bond halo would be {max(halo)} nodes ({3 * max(halo) * itemsize / 1e3:.1f} kB, "
          f"{max(halo) / gathered:.0%}), per device {halo}")
    return 0 if same and bond_only(args, sets, devices) else 1


def bond_only(args, sets, devices) -> bool:
    """The bond-only step split by XLA's partitioner and by a halo exchange, timed; both checked
    against one device."""
    import jax
    import numpy as np

    import pdjax
    from pdjax import integrator, partition

    sim = pdjax.setup(pdjax.load_scene(args.scene, sets + ["terms.contact=false", "run.arithmetic=displacement"]))
    split = partition.split(sim, devices)
    halo_chunk, reach = halo_step(sim, devices)
    n, steps = sim.n_nodes, args.steps

    def timed(call):
        jax.block_until_ready(call())  # compiles
        t0 = time.perf_counter()
        out = jax.block_until_ready(call())
        return 1e3 * (time.perf_counter() - t0) / steps, out

    results = {}
    for label, s in (("1 device", sim), ("partitioner", split)):
        st = integrator.initial_state(s.model, s.config, s.params)
        chunk = integrator.make_chunk(s.config, steps)
        results[label] = timed(lambda: chunk(st, s.model, s.params))
    st = partition.place_state(integrator.initial_state(split.model, split.config, split.params), split.config.parallel.nodes)
    state = (st.u, st.v, st.f, st.bonds.intact, st.bonds.s0, st.step)
    results["halo exchange"] = timed(lambda: halo_chunk(state, steps))
    ref = np.asarray(results["1 device"][1].u)
    print(f"bond-only step (no contact, displacement arithmetic; halo K = {reach} nodes at each cut):")
    ok = True
    for label, (ms, out) in results.items():
        u = np.asarray(out.u if hasattr(out, "u") else out[0])[:, :n]
        err = float(np.max(np.abs(u - ref)) / np.max(np.abs(ref)))
        ok &= err <= 1e-12
        print(f"  {label}: {ms:.2f} ms/step, {results['1 device'][0] / ms:.2f}x one device; "
              f"max |u - u_one| / max |u| = {err:.1e}")
    return ok


if __name__ == "__main__":
    sys.exit(main())
