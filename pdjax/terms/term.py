"""What a force term is: the interface the step (`pdjax.integrator`) and the observers
(`pdjax.observers`) loop over, so that a scene's terms are assembled, not written out in a ladder.

A term reads one `Frame` (the positions and what every term shares, computed once per force call)
and its own state, a field of `pdjax.model.State` named by ``Term.field`` ("" for none):

- ``weight(frame, state)``: its central-force weight on the pairs of the bond family [N, M], added
  to the others' and turned into force once (`pdjax.terms.pmb.pair_force`); None if it has none;
- ``apply(frame, state) -> (force density [3, N] or None, new state)``: its force outside the bond
  family, and its state after this force call;
- ``energy(frame, state) -> (energy in J, virial parts, other observables)``, for the observers.

Terms are Python objects chosen while tracing: a disabled term is absent from the compiled step.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax.numpy as jnp

from pdjax.bonds import Family


class Frame(NamedTuple):
    """One force call's shared inputs: the model and parameters, displacements u and positions x
    [3, N], the bond geometry and stretch [N, M] (None when no term acts on the bond family), the
    bonds' live weights [N, M] (0/1, or the smooth model's mu), the bond coefficients
    (`pdjax.material.bond_coefficients`), the step, and ``real`` (the nodes of a split plate without
    its padding, `pdjax.partition`)."""

    model: Any
    p: Any
    u: jnp.ndarray
    x: jnp.ndarray
    geom: Any  # pdjax.terms.pmb.BondGeometry
    s: Optional[jnp.ndarray]
    live: jnp.ndarray
    k: Any
    step: jnp.ndarray
    real: Callable[[jnp.ndarray], jnp.ndarray]

    @property
    def family(self) -> Family:
        return self.model.family


class Term(NamedTuple):
    """A force term (see the module docstring)."""

    name: str
    field: str
    weight: Optional[Callable[[Frame, Any], jnp.ndarray]]
    apply: Callable[[Frame, Any], tuple]
    energy: Callable[[Frame, Any], tuple]
