"""The checks a scene passes before it runs, beyond its file's schema (`pdjax.scene`), in the order
they apply.

`before_setup` raises `SceneError` before anything is built: JAX in 32-bit mode for a run that needs
64-bit (`pdjax.precision.require_x64`), bonds that would not fit in the machine's memory.  `errors`,
once the lattice is filled, for what makes a run meaningless whatever the user meant: a clamp region
that holds no node, clamps that hold every node, a time step that float32 cannot represent, a contact
list larger than the machine's memory; `limits_errors` for stability limits that come out NaN or zero,
and a time step far above them.  `forward_errors` and `forward_settings` for what the differentiable
forward (`pdjax.forward.make_forward`) cannot run. `warnings` returns what a user may mean but should know (LAMMPS would run it too): an indenter
that starts inside the target, one that crosses more than half a lattice spacing per step, [[pair]]
coefficients for node types no node has. `pdjax run` prints the warnings; ``output.warnings = false``
silences them.
"""

from __future__ import annotations

import math

import numpy as np

from pdjax.lattice import machine_memory
from pdjax.precision import require_x64
from pdjax.scene import SCHEMA, IndenterSection, Scene, SceneError
from pdjax.sizing import contact_capacities
from pdjax.stability import FAST_FRACTION, suggested_dt  # FAST_FRACTION: of a lattice spacing per step

# A time step above the sharp limit only warns: the energy guard stops such a run and names a step that
# runs.  This far above it (run.dt = 1 s, not 1e-7) every mode of the bond network would grow a
# millionfold a step, and an indenter can jump through the target between two steps and leave nothing
# to stop: refused.
FAR_ABOVE_LIMIT = 1000.0
# Bytes per entry of the contact list's arrays at a build (pdjax.neighbor.build): an int32 node index, a
# bool and an int64 slot index of XLA's; a lower bound of what the build takes.
CONTACT_ENTRY_BYTES = 13


# Setting up plate-impact at 0.25 mm (45225 nodes, 29.5 M bond ends) peaks at 2.7 GB resident: about
# 85 bytes per bond end; a run adds its own arrays, so 100 is the estimate's figure.
BYTES_PER_BOND_END = 100


def memory_estimate(scene: Scene) -> tuple[float, float, float]:
    """About how many nodes, bond ends and bytes discretising ``scene`` takes, from the target's volume
    (a block's, a cylinder's or a sphere's own) and the widest horizon, before anything is built."""
    a = scene.lattice.spacing
    h = max([scene.material.horizon] + [t.horizon for t in scene.pairs])
    reg = scene.target
    if reg.side != "in":  # no finite target: lattice.fill refuses it with its own message
        return 0.0, 0.0, 0.0
    box = reg.bounding_box()
    size = box[:, 1] - box[:, 0]
    fraction = {"cylinder": math.pi / 4, "sphere": math.pi / 6}.get(reg.shape, 1.0)  # of the box it fills
    nodes = fraction * float(np.prod(np.floor(size / a) + 1))
    ends = nodes * min(4.0 / 3.0 * math.pi * (h / a) ** 3, nodes)  # a horizon wider than the target: everyone
    return nodes, ends, (ends + nodes) * BYTES_PER_BOND_END


def before_setup(scene: Scene) -> None:
    """Raise SceneError for what stops a scene before it is discretised: JAX in 32-bit mode for a
    float64 or contact run, or a lattice and horizon whose bonds would not fit in this machine's memory."""
    require_x64(scene.run.dtype, contact=scene.terms.contact)
    nodes, ends, need = memory_estimate(scene)
    have = machine_memory()
    if have is not None and need > have:
        raise SceneError(f"scene fields 'lattice.spacing' = {scene.lattice.spacing!r} and 'material.horizon' = "
                         f"{scene.material.horizon!r}: about "
                         f"{nodes:.3g} nodes with {ends / max(nodes, 1):.3g} bonds each ({ends:.3g} bond ends), "
                         f"about {need / 2**30:.3g} GiB, more than this machine's {have / 2**30:.3g} GiB; use a "
                         "coarser spacing, a smaller horizon or a smaller target")


def errors(scene, x0: np.ndarray, clamped_by_region: list[np.ndarray]) -> None:
    """Raise SceneError for a clamp region that selects nothing, clamps that hold every node, a dt
    float32 cannot hold, or a contact list larger than the machine's memory."""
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
    if clamped_by_region and np.logical_or.reduce(clamped_by_region).all():
        raise SceneError(f"scene field 'clamp': the [[clamp]] regions hold every one of the {len(x0)} target nodes, "
                         "so nothing can move (side = 'out' selects the outside of a region)")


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
        raise SceneError(f"scene field 'run.dt' = {dt!r}: more than {FAR_ABOVE_LIMIT:g} times the sharp stability "
                         f"limit {lim.sharp:.3g} s of this bond network (2/omega_max), so no step of the run would "
                         f"mean anything; use run.dt <= {suggested_dt(dt, lim.sharp, lim.indenter_dt):.3g} s")


def forward_errors(scene: Scene, *, contact: bool, damage: str, gradient: str) -> None:
    """Raise for what `pdjax.forward.make_forward` cannot run: 32-bit JAX for a float64 or contact
    run (SceneError), a damage model or gradient it does not know, or a scene whose script runs in
    several LAMMPS runs (``run.setup_at``)."""
    require_x64(scene.run.dtype, contact=contact)
    if damage not in ("sharp", "smooth"):
        raise ValueError(f"damage = {damage!r}: must be 'sharp' or 'smooth'")
    if gradient not in ("full", "frozen"):
        raise ValueError(f"gradient = {gradient!r}: must be 'full' (exact) or 'frozen' (breaking at a frozen stretch)")
    if scene.run.setup_at:
        raise ValueError(f"scene field 'run.setup_at' = {list(scene.run.setup_at)!r}: the differentiable forward "
                         "runs the scene as one LAMMPS run; join the script's run commands, or use pdjax.run")


def forward_settings(*, steps: object, chunk: object, remat: str) -> None:
    """Raise ValueError for a differentiable forward's run length, checkpointed chunk or remat mode
    that it cannot take (`pdjax.forward.make_forward`, `Forward.replace`)."""
    if remat not in ("nested", "chunk", "none"):
        raise ValueError(f"remat = {remat!r}: must be 'nested' (chunks and steps checkpointed), 'chunk' or 'none'")
    if not (isinstance(steps, int) and steps > 0):
        raise ValueError(f"steps = {steps!r}: must be a positive integer")
    if not (isinstance(chunk, int) and chunk > 0):
        raise ValueError(f"chunk = {chunk!r}: must be a positive integer (steps per checkpointed chunk)")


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
