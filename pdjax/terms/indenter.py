"""Rigid indenters moving at constant velocity, LAMMPS ``fix indent K sphere`` and ``fix indent K plane``.

Sphere: every node closer than R to the centre gets the force density K (R - r)^2 along the outward
normal.  Plane (perpendicular to an axis, at position p): side lo pushes the nodes below p up the
axis with K (p - x)^2, side hi the nodes above p down with K (x - p)^2.  The potential is K/3 d^3
per unit volume, d the penetration.  The centre (or the plane) at step n is c0 + n dt v.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax.numpy as jnp

from pdjax.space import norm2
from pdjax.terms.term import Frame, Term


def center(step, dt, c0, velocity):
    return c0 + (step * dt) * velocity


def force(x: jnp.ndarray, ctr: jnp.ndarray, radius, stiffness) -> jnp.ndarray:
    """Sphere: force density [3, N] on nodes at positions x [3, N]."""
    d = x - ctr[:, None]
    r = jnp.sqrt(norm2(d))
    pen = radius - r
    inside = (pen > 0) & (r > 0)
    mag = jnp.where(inside, stiffness * pen * pen / jnp.where(r > 0, r, 1.0), 0.0)
    return mag * d


def depth(x: jnp.ndarray, ctr: jnp.ndarray, radius) -> jnp.ndarray:
    """Sphere: penetration of every node (0 outside) [N]."""
    return jnp.maximum(radius - jnp.sqrt(norm2(x - ctr[:, None])), 0.0)


def plane_force(x: jnp.ndarray, ctr: jnp.ndarray, axis: int, side: int, stiffness) -> jnp.ndarray:
    """Plane: force density [3, N]; side = +1 (lo) pushes up the axis, -1 (hi) down."""
    pen = plane_depth(x, ctr, axis, side)
    f = side * stiffness * pen * pen
    return jnp.stack([f if d == axis else jnp.zeros_like(f) for d in range(3)])


def plane_depth(x: jnp.ndarray, ctr: jnp.ndarray, axis: int, side: int) -> jnp.ndarray:
    """Plane: penetration of every node (0 on the free side) [N]."""
    return jnp.maximum(side * (ctr[axis] - x[axis]), 0.0)


class Indenter(NamedTuple):
    """An indenter's force density and penetration depth as functions of (x, centre, params)."""

    force: Callable
    depth: Callable


def make(shape: str, axis: int = 1, side: int = -1) -> Indenter:
    """The sphere or plane indenter; shape and orientation are static."""
    if shape == "plane":
        return Indenter(force=lambda x, c, p: plane_force(x, c, axis, side, p.indenter_stiffness),
                        depth=lambda x, c, p: plane_depth(x, c, axis, side))
    return Indenter(force=lambda x, c, p: force(x, c, p.indenter_radius, p.indenter_stiffness),
                    depth=lambda x, c, p: depth(x, c, p.indenter_radius))


def energy(pen: jnp.ndarray, stiffness, volume) -> jnp.ndarray:
    """Penalty energy in joules from the penetration depths [N]."""
    return jnp.sum(volume * stiffness * pen**3 / 3.0)


def term(shape: str, axis: int = 1, side: int = -1) -> Term:
    """The indenter term (LAMMPS fix indent), whose state is its force on the nodes in newtons [3]."""
    tool = make(shape, axis, side)

    def apply(fr: Frame, f_prev):
        ctr = center(fr.step, fr.p.dt, fr.p.indenter_center, fr.p.indenter_velocity)
        fi = tool.force(fr.x, ctr, fr.p)
        return fi, jnp.sum(fi * fr.model.volume, axis=1)

    def indenter_energy(fr: Frame, f_now):
        ctr = center(fr.step, fr.p.dt, fr.p.indenter_center, fr.p.indenter_velocity)
        pen = tool.depth(fr.x, ctr, fr.p)
        return (energy(pen, fr.p.indenter_stiffness, fr.model.volume), (),
                {"indenter_penetration": jnp.max(fr.real(pen))})

    return Term(name="indenter", field="indenter_force", weight=None, apply=apply, energy=indenter_energy)
