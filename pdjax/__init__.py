"""pdjax: differentiable bond-based peridynamics (PMB) for impact problems, in JAX.

Pipeline: scene (`pdjax.scene`) -> lattice and bonds (`pdjax.lattice`, `pdjax.bonds`) -> force terms
(`pdjax.terms`) -> integrator (`pdjax.integrator`) -> observers and metrics (`pdjax.observers`,
`pdjax.metrics`) -> output (`pdjax.output`).  `pdjax.simulation` ties them together.

Importing pdjax leaves JAX's 64-bit switch alone: a float64 run (``run.dtype = "float64"``, the
default, which validation against LAMMPS needs) asks for it first with `enable_x64` (the ``pdjax``
command line does), and `setup` raises SceneError when it was not (so does a float32 scene with
contact, whose cell search uses 64-bit integers); ``run.dtype = "float32"`` runs every floating-point
array in float32.  Compiled programs and per-scene set-up values are cached on
disk (`pdjax.cache`; ``PDJAX_CACHE_DIR=off`` disables it), and compiled programs in memory
(`clear_caches` frees them).
"""

import jax as _jax

from pdjax import cache as _cache

_cache.enable_compilation_cache()

from pdjax.version import __version__  # noqa: E402

from pdjax.precision import enable_x64  # noqa: E402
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


__all__ = ["clear_caches", "enable_x64", "Scene", "SceneError", "load_scene", "Simulation", "RunResult", "setup", "run",
           "resume", "UnstableRunError", "__version__"]
