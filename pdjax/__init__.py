"""pdjax: differentiable bond-based peridynamics (PMB) for impact problems, in JAX.

Pipeline: scene (`pdjax.scene`) -> lattice and bonds (`pdjax.lattice`, `pdjax.bonds`) -> force terms
(`pdjax.terms`) -> integrator (`pdjax.integrator`) -> observers and metrics (`pdjax.observers`,
`pdjax.metrics`) -> output (`pdjax.output`).  `pdjax.simulation` ties them together.

float64 is enabled on import (validation against LAMMPS needs it); a scene's ``run.dtype = "float32"``
still runs every array in float32.  Compiled programs and per-scene set-up values are cached on
disk (`pdjax.cache`; ``PDJAX_CACHE_DIR=off`` disables it), and compiled programs in memory
(`clear_caches` frees them).
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from pdjax import cache as _cache  # noqa: E402

_cache.enable_compilation_cache()

__version__ = "0.1.0"

from pdjax.scene import Scene, SceneError, load_scene  # noqa: E402
from pdjax.simulation import RunResult, Simulation, resume, run, setup  # noqa: E402
from pdjax.stability import UnstableRunError  # noqa: E402


def clear_caches() -> None:
    """Free every compiled program this process holds, pdjax's and JAX's.

    A long session (a notebook, many calibrations) that builds many different scenes keeps their
    programs; each holds XLA:CPU code mappings, and a process that reaches the kernel's limit
    (``vm.max_map_count``, often 65530) crashes inside XLA.  Call this between unrelated studies."""
    import gc

    from pdjax import runner

    runner.clear_programs()
    _jax.clear_caches()
    gc.collect()


__all__ = ["clear_caches", "Scene", "SceneError", "load_scene", "Simulation", "RunResult", "setup", "run", "resume",
           "UnstableRunError", "__version__"]
