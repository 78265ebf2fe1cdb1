"""Floating-point precision: importing pdjax leaves JAX's configuration alone (jax-md's practice).

JAX starts in 32-bit mode, where a float64 array silently comes out float32.  A program that runs
float64 (a scene's ``run.dtype = "float64"``, the default) asks for 64-bit mode itself, before it
creates any JAX array: ``pdjax.enable_x64()``.  The ``pdjax`` command line does so.  The contact
search keys its cells with 64-bit integers, so a float32 scene with contact needs 64-bit mode too.
"""

from __future__ import annotations

import jax
import numpy as np

from pdjax.errors import SceneError

_FIX = ('call pdjax.enable_x64() (or jax.config.update("jax_enable_x64", True), or set JAX_ENABLE_X64=1) before '
        'creating any JAX arrays')


def enable_x64() -> None:
    """Switch JAX to 64-bit mode, ``jax.config.update("jax_enable_x64", True)``; call it before creating arrays."""
    jax.config.update("jax_enable_x64", True)


def require_x64(dtype, *, contact: bool = False) -> None:
    """SceneError (a ValueError) naming the scene field when JAX is in 32-bit mode and the run needs 64-bit
    mode: ``dtype`` (the scene's run.dtype) is float64, or ``contact`` (terms.contact) is on."""
    if jax.config.jax_enable_x64:
        return
    if np.dtype(dtype) == np.float64:
        other = ('run.dtype = "float32" would not do, since the contact search (terms.contact = true) keys its '
                 'cells with 64-bit integers' if contact else 'or set run.dtype = "float32"')
        raise SceneError(f'scene field run.dtype = "float64": JAX is in 32-bit mode (jax_enable_x64 is off), where '
                         f'float64 arrays silently come out float32; {_FIX}; {other}')
    if contact:
        raise SceneError('scene field terms.contact = true: JAX is in 32-bit mode (jax_enable_x64 is off), and the '
                         f'contact search keys its cells with 64-bit integers, in a float32 run too; {_FIX}, or set '
                         'terms.contact = false')
