"""Physics sanity of a discretised scene, checked before it runs.

`errors` raises `SceneError` for what makes a run meaningless whatever the user meant: a clamp region
that holds no node, a time step that float32 cannot represent, a contact list larger than the machine's
memory; `limits_errors` for stability limits that come out NaN or zero, and a time step far above
them. `warnings` returns what a user may mean but should know (LAMMPS would run it too): an indenter
that starts inside the target, one that crosses more than half a lattice spacing per step, [[pair]]
coefficients for node types no node has. `pdjax run` prints the warnings; ``output.warnings = false``
silences them.
"""

from __future__ import annotations

import numpy as np

from pdjax.lattice import machine_memory
from pdjax.scene import SCHEMA, IndenterSection, SceneError
from pdjax.sizing import contact_capacities

# The indenter pushes a node while the node lies inside it; moving more than this many lattice spacings
# per step, it meets a node for fewer than 1 / FAST_FRACTION = 2 steps, so the penalty acts as a few
# kicks rather than a force the integrator follows, and the sphere can pass through a thin plate.
FAST_FRACTION = 0.5
# A time step above the sharp limit only warns: the energy guard stops such a run and names a step that
# runs.  This far above it (run.dt = 1 s, not 1e-7) every mode of the bond network would grow a
# millionfold a step, and an indenter can jump through the target between two steps and leave nothing
# to stop: refused.
FAR_ABOVE_LIMIT = 1000.0
# Bytes per entry of the contact list's arrays at a build (pdjax.neighbor.build): an int32 node index, a
# bool and an int64 slot index of XLA's; a lower bound of what the build takes.
CONTACT_ENTRY_BYTES = 13


def errors(scene, x0: np.ndarray, clamped_by_region: list[np.ndarray]) -> None:
    """Raise SceneError for a clamp region that selects nothing or a dt float32 cannot hold."""
    for i, sel in enumerate(clamped_by_region):
        if not sel.any():
            raise SceneError(f"scene field 'clamp.{i}': the region selects none of the {len(x0)} target nodes, so it "
                             "clamps nothing; check its centre, radius and side ('out' keeps the outside)")
    dt = scene.run.dt
    if scene.run.dtype == "float32" and dt < np.finfo(np.float32).tiny:
        raise SceneError(f"scene field 'run.dt' = {dt!r}: below float32's smallest normal number "
                         f"({np.finfo(np.float32).tiny:.3g}), so every step rounds it; use run.dtype = 'float64'")
    if scene.terms.contact:
        _contact_memory(scene, len(x0))


def _contact_memory(scene, n_nodes: int) -> None:
    """Raise SceneError when contact.capacity or contact.cell_capacity would size a contact list larger
    than this machine's memory (before JAX is asked for it; the list grows by itself on overflow)."""
    have = machine_memory()
    if have is None:
        return
    c = contact_capacities(scene, n_nodes)
    partner_rows = c.contact_active + max(c.contact_fast_active, c.contact_fast_auto // 8)
    for name, value, rows in (("capacity", c.contact_capacity, partner_rows),
                              ("cell_capacity", c.cell_capacity, 9 * c.contact_rows)):  # 9 rows of 3 cells a node
        need = float(rows) * value * CONTACT_ENTRY_BYTES
        if need > have:
            raise SceneError(f"scene field 'contact.{name}' = {value!r}: the contact list would take at least "
                             f"{need / 2**30:.3g} GiB ({rows} rows of {value} entries, {CONTACT_ENTRY_BYTES} bytes "
                             f"each), more than this machine's memory ({have / 2**30:.3g} GiB); the list grows by "
                             f"itself when it overflows, so leave it out (default {SCHEMA['contact'][name][1]})")


def limits_errors(lim, scene) -> None:
    """Raise SceneError when the stability limits of the bond network come out NaN or zero (parameters
    at the edge of floating point), or run.dt exceeds the sharp one `FAR_ABOVE_LIMIT` times."""
    for name, value in (("sharp", lim.sharp), ("Silling-Askari", lim.silling_askari)):
        if not value > 0:  # NaN too
            m = scene.material
            raise SceneError(f"scene fields 'material.density' = {m.density!r} and the micromodulus "
                             f"{scene.micromodulus:.4g}: the {name} stability limit comes out {value!r} s, so no "
                             "time step can be checked; give physical values (aluminium: 2700 kg/m^3, 7.8e22 N/m^6)")
    dt = scene.run.dt
    if dt > FAR_ABOVE_LIMIT * lim.sharp:
        from pdjax.stability import suggested_dt  # stability imports this module

        raise SceneError(f"scene field 'run.dt' = {dt!r}: more than {FAR_ABOVE_LIMIT:g} times the sharp stability "
                         f"limit {lim.sharp:.3g} s of this bond network (2/omega_max), so no step of the run would "
                         f"mean anything; use run.dt <= {suggested_dt(dt, lim.sharp, lim.indenter_dt):.3g} s")


def warnings(scene, x0: np.ndarray, present_types: np.ndarray) -> list[str]:
    """What a user may mean but should know, one sentence each."""
    out = []
    a, dt = scene.lattice.spacing, scene.run.dt
    ind = scene.indenter if scene.terms.indenter else None
    if ind is not None:
        v = np.asarray(ind.velocity, float)
        speed = float(np.linalg.norm(v))
        frac = speed * dt / a
        if frac > FAST_FRACTION:
            out.append(f"the indenter moves {frac:.2g} x the lattice spacing per step (|velocity| run.dt / spacing); above "
                       f"{FAST_FRACTION:g} a node meets it for under {1 / FAST_FRACTION:g} steps and it can pass "
                       f"through the target instead of pushing it; run.dt <= {FAST_FRACTION * a / speed:.3g} s keeps "
                       f"it at {FAST_FRACTION:g}")
        inside, depth = _overlap(ind, x0)
        if inside:
            out.append(f"the indenter starts inside the target: {inside} nodes lie within it at t = 0, the deepest "
                       f"{1e3 * depth:.3g} mm in; they are pushed out at once with the force of that penetration "
                       "(indenter.center or indenter.position places it clear)")
    for i, pair in enumerate(scene.pairs):
        missing = sorted(set(pair.types) - set(int(t) for t in present_types))
        if missing:
            out.append(f"[[pair]] {i + 1} (types {list(pair.types)}): no node has type {missing[0]} (types present: "
                       f"{', '.join(str(int(t)) for t in present_types)}), so these coefficients are never used")
    return out


def _overlap(ind: IndenterSection, x0: np.ndarray) -> tuple[int, float]:
    """(nodes inside the indenter at t = 0, the deepest penetration in m)."""
    if ind.shape == "sphere":
        d = ind.radius - np.linalg.norm(x0 - np.asarray(ind.center, float), axis=1)
    else:  # a plane: 'lo' pushes nodes below it up, 'hi' nodes above it down
        ax = "xyz".index(ind.axis)
        d = (ind.position - x0[:, ax]) if ind.side == "lo" else (x0[:, ax] - ind.position)
    hit = d > 0
    return int(hit.sum()), float(d[hit].max()) if hit.any() else 0.0
