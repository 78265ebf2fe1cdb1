"""On-disk caches that make a second launch of the same scene start sooner.

- Small values computed once per scene (the sharp time-step limit's power iteration), stored as JSON
  under a digest of every array they depend on.  On by default.
- XLA's persistent compilation cache: a compiled chunk is stored under a digest of its program, so a
  run of a scene compiled before skips compilation (most of the start-up time of `pdjax run`).
  ``PDJAX_XLA_CACHE=off`` turns it off alone.  A crash inside its write or read comes from the
  process running out of memory mappings (the cause of all three examined), which crashes XLA
  without the cache too, so turning the cache off does not avoid it (`pdjax.clear_caches`;
  studies/memory-mappings/README.md).

Both live in ``$PDJAX_CACHE_DIR`` (default ``~/.cache/pdjax``); ``PDJAX_CACHE_DIR=off`` turns them off.
A cache that cannot be written (read-only home, full disk) is skipped silently: it only saves time.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

_OFF = ("", "0", "off", "none", "false")


def directory() -> Path | None:
    """The cache directory, or None when caching is off."""
    raw = os.environ.get("PDJAX_CACHE_DIR")
    if raw is not None and raw.strip().lower() in _OFF:
        return None
    return Path(raw).expanduser() if raw else Path.home() / ".cache" / "pdjax"


def enable_compilation_cache() -> None:
    """Point JAX's persistent compilation cache at ``directory()/xla`` unless ``PDJAX_XLA_CACHE=off``
    (or the user set a cache directory for JAX)."""
    import jax

    root = directory()
    wanted = os.environ.get("PDJAX_XLA_CACHE", "on").strip().lower() not in _OFF
    if root is None or not wanted or jax.config.jax_compilation_cache_dir:
        return
    try:
        (root / "xla").mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    jax.config.update("jax_compilation_cache_dir", str(root / "xla"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)  # the default run's chunk compiles in 0.2 s
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def digest(*parts) -> str:
    """A hex digest of numbers, strings and arrays (their dtype, shape and bytes)."""
    h = hashlib.sha256()
    for part in parts:
        a = np.asarray(part)
        h.update(f"{a.dtype}{a.shape};".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:32]


def load_value(key: str) -> float | None:
    root = directory()
    if root is None:
        return None
    try:
        return float(json.loads((root / "values" / f"{key}.json").read_text())["value"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def store_value(key: str, value: float) -> None:
    root = directory()
    if root is None or not math.isfinite(value):  # a NaN is a bug to see again, not a result to keep
        return
    try:
        (root / "values").mkdir(parents=True, exist_ok=True)
        tmp = root / "values" / f"{key}.{os.getpid()}.tmp"
        tmp.write_text(json.dumps({"value": value}))
        tmp.replace(root / "values" / f"{key}.json")  # atomic: a reader never sees half a file
    except OSError:
        pass
