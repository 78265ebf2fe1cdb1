"""pdjax's PMB material as a jax-md energy function (optional: ``pip install -e '.[jaxmd]'``).

pdjax steps its own plates (`pdjax.integrator`): jax-md's neighbour lists measured 29-125x slower than
pdjax's contact list (studies/jaxmd-neighbor/README.md).  A jax-md user can still take the material into
jax-md's integrators, or add it to jax-md potentials: `bond_energy` is the PMB strain energy of the intact bond
family as a function of positions ``R`` [N, 3], in jax-md's conventions (``displacement(Ra, Rb) = Ra -
Rb``, from ``jax_md.space``), with no breakage, contact or indenter; `masses` are the nodes' masses
(density x volume).  Stepped with ``jax_md.simulate.nve`` it is pdjax's elastic run: the force,
-dE/dR, is each node's force density times its volume (`pdjax.terms.pmb`), and both integrators are
velocity Verlet (tests/test_jaxmd.py: 200 steps of a bar agree to 1e-17 m and 1e-11 of its speed).
jax-md's Verlet rounds the time step to float32 (its ``f32(dt)``): give it one float32 holds, such as
``float(np.float32(dt))``, and the same to pdjax, or the two runs differ by that rounding (5e-9 of dt).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from pdjax.simulation import Simulation


def _one_material(sim: Simulation) -> float:
    c = np.asarray(sim.params.micromodulus)
    if c.ndim != 0 or sim.model.family.pair is not None:
        raise ValueError("pdjax.jaxmd: the scene has several node types (per-pair tables); bond_energy takes one "
                         "material (a scene without [[types]])")
    return float(c)


def bond_energy(sim: Simulation, displacement: Callable | None = None) -> Callable[..., jnp.ndarray]:
    """``energy(R) -> joules``: 1/4 sum_i V_i sum_j c V_j lam s_ij^2 r0_ij over the bond family of
    ``sim`` (each bond stored at both ends), s = |R_i - R_j| / r0 - 1.  ``displacement``: a jax-md
    displacement function (default ``jax_md.space.free()``'s, R_a - R_b).  Positions in metres."""
    c = _one_material(sim)
    fam, volume = sim.model.family, jnp.asarray(sim.model.volume)
    nbr, mask = jnp.asarray(fam.nbr), jnp.asarray(fam.mask)
    r0, vlam = jnp.broadcast_to(fam.r0, mask.shape), jnp.broadcast_to(fam.vlam, mask.shape)
    if displacement is None:
        displacement = lambda ra, rb: ra - rb  # noqa: E731 (jax_md.space.free's)
    pairwise = jax.vmap(jax.vmap(displacement, (None, 0)), (0, 0))

    def energy(R: jnp.ndarray, **unused) -> jnp.ndarray:
        d = pairwise(R, R[nbr])  # [N, M, 3]; a padding slot is the node itself: length 0
        d = jnp.where(mask[..., None], d, 1.0)  # so that no sqrt of 0 is differentiated
        s = jnp.where(mask, jnp.sqrt(jnp.sum(d * d, axis=-1)) / r0 - 1.0, 0.0)
        return 0.25 * c * jnp.sum(volume[:, None] * vlam * s * s * r0)

    return energy


def masses(sim: Simulation) -> jnp.ndarray:
    """[N] node masses (kg): density x volume, as jax-md's integrators take them."""
    return jnp.asarray(sim.params.density) * jnp.asarray(sim.model.volume)


def positions(sim: Simulation) -> jnp.ndarray:
    """[N, 3] reference positions (m), jax-md's layout (pdjax keeps [3, N])."""
    return jnp.asarray(sim.model.x0).T
