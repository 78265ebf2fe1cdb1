"""Scene set-up helpers: what `pdjax.simulation.setup` derives from a scene besides the lattice and
the bonds: node types (`node_types`), per-pair coefficient tables (`pair_tables`), the physical
parameters (`params_from_scene`), initial velocities (`velocity_field`, `initial_velocity`) and the
static configuration (`config_from_scene`).  `pdjax.simulation` re-exports them."""

from __future__ import annotations

from typing import Sequence

import jax.numpy as jnp
import numpy as np

from pdjax import sizing
from pdjax.lattice import AXES
from pdjax.model import Config, Params
from pdjax.scene import Scene, VelocitySection
from pdjax.terms import bond_kernel, contact_kernel


def node_types(scene: Scene, x0: np.ndarray) -> np.ndarray:
    """Type of every node: 1, then each [[types]] region in order (LAMMPS ``set region R type T``)."""
    t = np.ones(len(x0), dtype=np.int32)
    for ty, region in scene.types:
        t[region.inside(x0, scene.lattice.spacing)] = ty
    return t


def pair_tables(scene: Scene, present: np.ndarray) -> dict[str, np.ndarray] | None:
    """(T+1) x (T+1) tables of c, horizon, s00, alpha ([material] for every pair, then [[pair]]
    entries), or None when the node types present all share the [material] coefficients."""
    m = scene.material
    t1 = int(max([int(present.max())] + [max(p.types) for p in scene.pairs])) + 1
    base = {"c": scene.micromodulus, "horizon": m.horizon, "s00": m.s00, "alpha": m.alpha}
    tab = {k: np.full((t1, t1), v, dtype=np.float64) for k, v in base.items()}
    for p in scene.pairs:
        i, j = p.types
        for k, v in (("c", p.micromodulus), ("horizon", p.horizon), ("s00", p.s00), ("alpha", p.alpha)):
            tab[k][i, j] = tab[k][j, i] = v
    live = np.ix_(present, present)
    if all(np.all(tab[k][live] == base[k]) for k in tab):
        return None
    return tab


def params_from_scene(scene: Scene, dtype, tables: dict | None = None) -> Params:
    m, ind = scene.material, scene.indenter
    a = lambda v: jnp.asarray(v, dtype)
    if ind is None:  # no indenter: its parameters are zero
        stiffness, radius, center, velocity = 0.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    elif ind.shape == "plane":  # a plane's centre lies on its axis at its position
        stiffness, radius, velocity = ind.stiffness, 0.0, ind.velocity
        center = tuple(ind.position if d == AXES[ind.axis] else 0.0 for d in range(3))
    else:
        stiffness, radius, velocity = ind.stiffness, ind.radius or 0.0, ind.velocity
        center = ind.center or (0.0, 0.0, 0.0)
    c, s00, alpha = scene.micromodulus, m.s00, m.alpha
    if tables is not None:
        c, s00, alpha = (tables[k].ravel() for k in ("c", "s00", "alpha"))
    return Params(
        micromodulus=a(c), density=a(m.density), s00=a(s00), alpha=a(alpha),
        dt=a(scene.run.dt), indenter_stiffness=a(stiffness), indenter_radius=a(radius),
        indenter_center=a(center), indenter_velocity=a(velocity), damage_width=a(scene.damage.width),
    )


def velocity_field(tables: Sequence[VelocitySection], x0: np.ndarray) -> np.ndarray:
    """[N, 3] velocities of [[velocity]] tables applied in order (LAMMPS ``velocity all set`` / ``ramp``,
    ``sum no|yes``; a ramp gives vlo below lo and vhi above hi)."""
    v = np.zeros_like(x0)
    for t in tables:
        if t.kind == "set":
            new = np.broadcast_to(np.asarray(t.value), x0.shape)
            v = v + new if t.sum else np.array(new)
        else:
            c, ax = AXES[t.component], AXES[t.axis]
            frac = np.clip((x0[:, ax] - t.lo) / (t.hi - t.lo), 0.0, 1.0)
            ramp = t.vlo + frac * (t.vhi - t.vlo)
            v[:, c] = v[:, c] + ramp if t.sum else ramp
    return v


def initial_velocity(scene: Scene, x0: np.ndarray, clamped: np.ndarray) -> np.ndarray | None:
    """Initial velocities of the scene, clamped nodes at rest; None when the scene starts at rest."""
    if not scene.velocities:
        return None
    v = velocity_field(scene.velocities, x0)
    v[clamped] = 0.0
    return v if np.any(v) else None


def config_from_scene(scene: Scene, has_clamps: bool, n_nodes: int, tables: dict | None = None) -> Config:
    t, ind = scene.terms, scene.indenter
    breakage = t.breakage and t.bonds
    any_alpha = scene.material.alpha != 0.0 if tables is None else bool(np.any(tables["alpha"] != 0.0))
    plane = ind is not None and ind.shape == "plane"
    shape = dict(indenter_shape="sphere" if ind is None else ind.shape, indenter_axis=AXES[ind.axis] if plane else 1,
                 indenter_side=(1 if ind.side == "lo" else -1) if plane else -1)
    return Config(absolute_positions=scene.run.arithmetic == "lammps", bonds=t.bonds, breakage=breakage, s0_history=breakage and any_alpha,
                  contact=t.contact, indenter=t.indenter, clamp=has_clamps, dtype=scene.run.dtype,
                  contact_skin=scene.contact.skin, capacities=sizing.contact_capacities(scene, n_nodes),
                  damage=scene.damage.model, bond_gather=scene.run.gather,
                  bond_kernel=bond_kernel.choose(scene.run.bond_kernel, bonds=t.bonds, one_material=tables is None),
                  contact_kernel=contact_kernel.choose(scene.run.contact_kernel, used=t.contact,
                                                       one_material=tables is None),
                  first_break=1 if 0 in scene.run.setup_at else 2,
                  deflection_axis=scene.impact_axis if scene.metrics.track_deflection else None, **shape)
