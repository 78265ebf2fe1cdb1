"""Compiled kernels: C++ built against the installed jaxlib's XLA FFI headers on first use.

The kernel is compiled once per machine, jaxlib version and source (13-15 s here), and kept in
``$PDJAX_CACHE_DIR/native`` (`pdjax.cache`; a temporary directory when caching is off).  Building
against the jaxlib that runs it, instead of at ``pip install``, keeps the headers and the runtime of
one version together, and needs no compiler in pip's build environment.  Where no C++ compiler is
found or the build fails, `load` returns the reason in one line and pdjax runs its JAX kernel.
``PDJAX_NATIVE=off`` turns the compiled kernels off.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

SOURCE = Path(__file__).with_name("bond_family.cc")
TARGETS = {"float64": "pdjax_bond_family_f64", "float32": "pdjax_bond_family_f32"}
SYMBOLS = {"float64": "PdjaxBondFamilyF64", "float32": "PdjaxBondFamilyF32"}
# No contraction into fused multiply-adds, so each bond's arithmetic is the JAX kernel's; the other
# flags change no value (no errno, no trapping) but let the slot loop vectorise for this CPU.
FLAGS = ["-O3", "-std=c++17", "-shared", "-fPIC", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math",
         "-fopenmp-simd", "-march=native"]

_state: dict = {}


def compiler() -> str | None:
    """The C++ compiler: ``$CXX``, else g++, c++ or clang++ on the PATH."""
    for name in [os.environ.get("CXX"), "g++", "c++", "clang++"]:
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _cpu() -> str:
    """What -march=native compiles for: the processor's model and flags (a shared cache directory on
    a cluster of mixed nodes then holds one build per kind of node)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor()
    keep = [ln for ln in text.splitlines() if ln.split(":")[0].strip() in ("model name", "flags", "Features")]
    return "\n".join(sorted(set(keep)))


def _library_path(cxx: str) -> Path:
    """Where the build for this source, compiler, jaxlib and processor is kept."""
    import jaxlib

    from pdjax import cache

    key = hashlib.sha256()
    for part in (SOURCE.read_bytes(), " ".join(FLAGS).encode(), jaxlib.__version__.encode(), cxx.encode(),
                 platform.machine().encode(), sys.platform.encode(), _cpu().encode()):
        key.update(part)
    root = cache.directory()
    root = Path(tempfile.gettempdir()) / f"pdjax-native-{os.getuid()}" if root is None else root / "native"
    return root / f"bond_family-{key.hexdigest()[:16]}.so"


def _build(cxx: str, out: Path) -> str | None:
    """Compile the kernel to ``out`` (written apart, then renamed: parallel builds cannot clash)."""
    import jax

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
    cmd = [cxx, *FLAGS, f"-I{jax.ffi.include_dir()}", str(SOURCE), "-o", str(tmp)]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except (OSError, subprocess.SubprocessError) as e:
        return f"{Path(cxx).name} could not run ({e})"
    if done.returncode != 0:
        first = next((ln for ln in done.stderr.splitlines() if "error" in ln), done.stderr.strip()[:200])
        return f"{Path(cxx).name} failed: {first}"
    os.replace(tmp, out)
    return None


def load() -> str | None:
    """Build (once) and register the compiled kernels with XLA; None when they are ready, else why not."""
    if "error" in _state:
        return _state["error"]
    _state["error"] = _load()
    return _state["error"]


def _load() -> str | None:
    if os.environ.get("PDJAX_NATIVE", "").strip().lower() in ("0", "off", "false", "none"):
        return "PDJAX_NATIVE=off"
    cxx = compiler()
    if cxx is None:
        return "no C++ compiler found (g++, c++ or clang++; $CXX names another)"
    try:
        path = _library_path(cxx)
        if not path.exists():
            print(f"pdjax: building the compiled bond kernel with {Path(cxx).name} (once for this machine and "
                  "jaxlib, about 15 s)", file=sys.stderr, flush=True)
            why = _build(cxx, path)
            if why is not None:
                return why
        lib = ctypes.CDLL(str(path))
        import jax

        for dtype, target in TARGETS.items():
            jax.ffi.register_ffi_target(target, jax.ffi.pycapsule(getattr(lib, SYMBOLS[dtype])), platform="cpu")
    except Exception as e:  # noqa: BLE001 - any failure here means: run the JAX kernel instead
        return f"{type(e).__name__}: {e}".splitlines()[0]
    _state["library"] = lib
    return None


def available() -> bool:
    return load() is None
