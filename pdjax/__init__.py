"""pdjax: differentiable bond-based peridynamics (PMB) for impact problems, in JAX.

Pipeline: scene (`pdjax.scene`) -> lattice and bonds (`pdjax.lattice`, `pdjax.bonds`) -> force terms
(`pdjax.terms`) -> integrator (`pdjax.integrator`) -> observers and metrics (`pdjax.observers`,
`pdjax.metrics`) -> output (`pdjax.output`).  `pdjax.simulation` ties them together.

float64 is enabled on import (validation against LAMMPS needs it); a scene's ``run.dtype = "float32"``
still runs every array in float32.  Compiled programs and per-scene set-up values are cached on
disk (`pdjax.cache`; ``PDJAX_CACHE_DIR=off`` disables it).
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from pdjax import cache as _cache  # noqa: E402

_cache.enable_compilation_cache()

__version__ = "0.1.0"

from pdjax.scene import Scene, SceneError, load_scene  # noqa: E402
from pdjax.simulation import RunResult, Simulation, run, setup  # noqa: E402
from pdjax.stability import UnstableRunError  # noqa: E402

__all__ = ["Scene", "SceneError", "load_scene", "Simulation", "RunResult", "setup", "run", "UnstableRunError",
           "__version__"]
