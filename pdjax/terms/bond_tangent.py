"""Derivatives of the compiled bond-family kernel (`pdjax.terms.bond_kernel`) by compiled kernels.

pdjax/native/bond_tangent.cc computes the tangent of one force call (forward mode: the derivative of
the force, the smooth history and s0 in the displacements, the history, s0 and the six coefficients)
and its transpose (reverse mode).  Both recompute each bond from the positions, so differentiating a
step keeps no per-bond residuals: reverse mode through a checkpointed run holds little more than the
states at its checkpoints.

JAX sees the tangent as one linear primitive, ``pdjax_bond_tangent``, whose transpose rule is the
adjoint kernel: `jax.jvp` and `jax.jacfwd` run the tangent kernel, `jax.grad`, `jax.vjp` and
`jax.jacrev` the adjoint, and `jax.vmap` of either runs the members one after another.  Second
derivatives (the tangent's own derivative) are not defined: take them with run.bond_kernel = "jax".
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

from pdjax import native

RESIDUALS = 13  # bond_kernel._inputs: positions, lattice arrays, breakage state, coefficients, step

tangent_p = Primitive("pdjax_bond_tangent")
tangent_p.multiple_results = True


def _tangent_call(*args, absolute, mode, contact, history, first_break, frozen):
    """The tangent kernel: residuals (bond_kernel._inputs) and the tangents of positions [3, N],
    history, s0 and coefficients [6] -> tangents of (f, history, s0)."""
    lin = args[RESIDUALS:]
    dtype = jnp.dtype(lin[0].dtype).name
    shapes = [jax.ShapeDtypeStruct(lin[d].shape, lin[d].dtype) for d in range(3)]
    kernel = jax.ffi.ffi_call(native.target("bond_tangent", dtype), shapes, vmap_method="sequential")
    return kernel(*args, absolute=absolute, mode=mode, contact=contact, history=history, first_break=first_break,
                  frozen=frozen)


def _adjoint_call(args, cts, absolute, mode, contact, history, first_break, frozen):
    """The adjoint kernel: residuals and the cotangents of (f, history, s0) -> cotangents of the
    positions, history, s0 and coefficients."""
    res = args[:RESIDUALS]
    dtype = jnp.dtype(res[0].dtype).name
    shapes = [jax.ShapeDtypeStruct(res[0].shape, res[0].dtype), jax.ShapeDtypeStruct(cts[1].shape, cts[1].dtype),
              jax.ShapeDtypeStruct(cts[2].shape, cts[2].dtype), jax.ShapeDtypeStruct((6,), res[0].dtype)]
    kernel = jax.ffi.ffi_call(native.target("bond_adjoint", dtype), shapes, vmap_method="sequential")
    return kernel(*res, *cts, absolute=absolute, mode=mode, contact=contact, history=history,
                  first_break=first_break, frozen=frozen)


def _abstract(*args, **params):
    return [jax.core.ShapedArray(a.shape, a.dtype) for a in args[RESIDUALS:RESIDUALS + 3]]


def _batch(args, dims, **params):
    return jax.vmap(partial(_tangent_call, **params), in_axes=dims)(*args), (0, 0, 0)


def _transpose(cts, *args, **params):
    if any(ad.is_undefined_primal(a) for a in args[:RESIDUALS]):
        raise NotImplementedError("the compiled bond kernel's tangent is linear in the tangents only")
    lin = args[RESIDUALS:]
    avals = [a.aval if ad.is_undefined_primal(a) else jax.typeof(a) for a in lin]
    cts = [jnp.zeros(a.shape, a.dtype) if type(ct) is ad.Zero else ct for ct, a in zip(cts, avals)]
    out = _adjoint(tuple(args[:RESIDUALS]), tuple(cts), tuple(sorted(params.items())))
    return [None] * RESIDUALS + [g if ad.is_undefined_primal(a) else None for g, a in zip(out, lin)]


def _no_second_derivative(*args, **params):
    raise NotImplementedError("second derivatives (jax.hessian, a jvp of a grad) of the compiled bond kernel are "
                              "not available; set run.bond_kernel = \"jax\" (or Config.bond_kernel = \"jax\") for them")


@partial(jax.custom_jvp, nondiff_argnums=(2,))
def _adjoint(args, cts, params: tuple):
    """The adjoint kernel, whose own derivative (a second derivative of the force call) is refused."""
    return _adjoint_call(args, cts, **dict(params))


_adjoint.defjvp(_no_second_derivative)


tangent_p.def_impl(_tangent_call)
tangent_p.def_abstract_eval(_abstract)
mlir.register_lowering(tangent_p, mlir.lower_fun(_tangent_call, multiple_results=True))
batching.primitive_batchers[tangent_p] = _batch
ad.primitive_transposes[tangent_p] = _transpose
ad.primitive_jvps[tangent_p] = _no_second_derivative


def tangent(inputs, tangents, *, absolute: bool, mode: int, contact: bool, history: bool, first_break: int,
            frozen: bool):
    """Tangents (f [3, N], history, s0) of one force call at ``inputs`` (bond_kernel._inputs) along
    ``tangents`` = (positions [3, N], history, s0, coefficients [6]); a placeholder [1] stands for a
    field the variant does not have, as in the kernel's inputs."""
    return tangent_p.bind(*inputs, *tangents, absolute=int(absolute), mode=int(mode), contact=int(contact),
                          history=int(history), first_break=int(first_break), frozen=int(frozen))


def zero_tangent(x):
    """The zero tangent of a primal (a float0 array for bool and integer primals)."""
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros(x.shape, x.dtype)
    return np.zeros(x.shape, jax.dtypes.float0)
