"""The pieces a simulation is made of: static configuration, discretisation, parameters, state.

- `Config`: what is switched on, the contact list's capacities, the parallel layout.  Static: changing it recompiles, and a disabled
  term is absent from the traced step, not multiplied by zero.
- `Model`: the discretised body (reference positions, volumes, bond family, clamped nodes).
- `Params`: the physical numbers, a pytree of scalars that jax.grad / jax.vmap can act on.
- `State`: what the time stepping carries.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp

from pdjax.bonds import Family
from pdjax.neighbor import ContactList


@dataclass(frozen=True)
class Capacities:
    """Array sizes of the contact list (`pdjax.neighbor`).  The run core grows them when a list
    overflows (`pdjax.runner`); they only pad arrays, so no value of theirs changes a result."""

    contact_capacity: int = 16  # partners per contact-list row
    cell_capacity: int = 32
    contact_rows: int = 64  # mobile nodes the contact list can hold
    contact_fast: int = 0  # fastest nodes searched at every step instead of rebuilding the list (pdjax.neighbor)
    contact_active: int = 64  # contact-list rows that found a partner (the rest are not kept)
    contact_fast_active: int = 16  # fast nodes with a partner at one step
    contact_fast_auto: int = 0  # contact_fast to switch to once list rebuilds dominate (pdjax.sizing.fast_if_due)


@dataclass(frozen=True)
class Parallel:
    """How a run is spread: the vmap (and device) axes over which the members of a batch share their
    contact-list rebuilds (`pdjax.forward.Forward.map`), and the plate's nodes split over devices
    (`pdjax.partition.NodeSplit`; None: one device)."""

    rebuild_axis: Optional[str | tuple] = None
    nodes: Any = None


@dataclass(frozen=True)
class Config:
    """Static choices: the terms switched on and how they compute (``s0_history`` is False when
    alpha == 0, then s0 is the constant s00), the contact list's `Capacities` and the `Parallel`
    layout.  `replace` takes a field of any of the three."""

    bonds: bool = True
    breakage: bool = True
    s0_history: bool = True
    contact: bool = True
    indenter: bool = True
    clamp: bool = False
    dtype: str = "float64"
    contact_skin: float = 0.5  # lattice spacings
    absolute_positions: bool = False  # float64: positions and stretches rounded as LAMMPS rounds them
    indenter_shape: str = "sphere"  # or "plane"
    indenter_axis: int = 1  # plane: the axis it is perpendicular to
    indenter_side: int = -1  # plane: +1 for side lo (pushes up the axis), -1 for side hi
    damage: str = "sharp"  # or "smooth" (pdjax.terms.smooth_breakage), with Params.damage_width
    damage_gradient: str = "full"  # or "frozen": smooth breaking differentiated at a frozen stretch
    bond_gather: str = "coordinates"  # or "rows": how bond partners are read (pdjax.terms.pmb.partners)
    bond_kernel: str = "jax"  # or "compiled": the bond family in one compiled pass (pdjax.terms.bond_kernel)
    contact_kernel: str = "jax"  # or "compiled": pairs outside the family searched per call (pdjax.terms.contact_kernel)
    first_break: int = 2  # no s0 history: the first step that can break bonds (1 after a set-up at step 0, integrator.initial_state)
    deflection_axis: Optional[int] = None  # follow each node's deflection along this axis at every step (pdjax.deflection)
    capacities: Capacities = Capacities()
    parallel: Parallel = Parallel()

    def replace(self, **changes: Any) -> "Config":
        """A copy with ``changes``, each a field of Config, of its `Capacities` or of its `Parallel`."""
        parts = {}
        for name, cls in (("capacities", Capacities), ("parallel", Parallel)):
            own = {k: changes.pop(k) for k in [f.name for f in dataclasses.fields(cls)] if k in changes}
            if own:
                parts[name] = dataclasses.replace(getattr(self, name), **own)
        return dataclasses.replace(self, **changes, **parts)


@partial(jax.tree_util.register_dataclass,
         data_fields=["x0", "volume", "family", "free", "types", "contact_horizon"],
         meta_fields=["spacing", "horizon", "type_slots"])
@dataclass(frozen=True)
class Model:
    """x0 [3, N] reference positions, volume [N], family, free [N] (1 for moving nodes, 0 clamped);
    spacing (lattice spacing a) and horizon (delta, the largest of all pairs) are static.  With several
    node types: types [N] and contact_horizon, the flattened per-pair horizon table (inf where a pair's
    horizon is 0), and type_slots, the side T + 1 of the per-pair tables (`pdjax.material`); all three
    None with one material."""

    x0: jnp.ndarray
    volume: jnp.ndarray
    family: Family
    free: jnp.ndarray
    spacing: float
    horizon: float
    types: Optional[jnp.ndarray] = None
    contact_horizon: Optional[jnp.ndarray] = None
    type_slots: Optional[int] = None

    @property
    def n(self) -> int:
        return int(self.x0.shape[1])


class Params(NamedTuple):
    """Physical parameters (SI units): micromodulus c, density rho, critical stretch s00 and alpha
    (scalars, or flattened per-type-pair tables, see `pdjax.material`),
    time step dt, indenter stiffness k, radius, centre at t = 0 [3] and velocity [3], and the width w
    of the smooth damage model (unused by the sharp one).  A plane indenter sits at the centre's
    coordinate along its axis."""

    micromodulus: jnp.ndarray
    density: jnp.ndarray
    s00: jnp.ndarray
    alpha: jnp.ndarray
    dt: jnp.ndarray
    indenter_stiffness: jnp.ndarray
    indenter_radius: jnp.ndarray
    indenter_center: jnp.ndarray
    indenter_velocity: jnp.ndarray
    damage_width: jnp.ndarray = 0.1


class State(NamedTuple):
    """step; displacement u and velocity v [3, N]; force density f [3, N] at the current positions;
    the bonds' breakage state (`pdjax.terms.breakage.SharpBonds` or
    `pdjax.terms.smooth_breakage.SmoothBonds`; None without breakage); the contact list (None without
    contact); the indenter's force on the nodes (newtons, [3]) and the work it has done (J); each
    node's peak and summed deflection (`pdjax.deflection.Deflection`; None unless
    ``Config.deflection_axis`` is set)."""

    step: jnp.ndarray
    u: jnp.ndarray
    v: jnp.ndarray
    f: jnp.ndarray
    bonds: Any
    contact: Optional[ContactList]
    indenter_force: jnp.ndarray
    indenter_work: jnp.ndarray
    deflection: Any = None
