import os

import pytest

# Tests must not depend on what earlier runs left on disk: the caches (time-step limits, compiled
# programs) go to a fresh directory per session unless the caller names one.
if "PDJAX_CACHE_DIR" not in os.environ:
    import tempfile

    os.environ["PDJAX_CACHE_DIR"] = tempfile.mkdtemp(prefix="pdjax-test-cache-")
# pytest -n: each worker its own cache, since JAX writes a compiled program without a lock and
# another process could read it half written
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ["PDJAX_CACHE_DIR"] = os.path.join(os.environ["PDJAX_CACHE_DIR"], os.environ["PYTEST_XDIST_WORKER"])

import jax

# importing pdjax leaves JAX in 32-bit mode (pdjax.enable_x64): the tests run float64 scenes, so ask for it
jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Each test module's compiled programs are freed after it: a full run compiles thousands, and a
    process holding them all reaches vm.max_map_count and crashes inside XLA (see pdjax.clear_caches)."""
    yield
    import pdjax

    pdjax.clear_caches()
