"""Compiled kernels: C++ built against the installed jaxlib's XLA FFI headers on first use.

The kernels (the bond family's, bond_family.cc, and the contact search's, contact.cc) are compiled
into one library once per machine, jaxlib version and source (about 20 s here), and kept in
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

from pdjax.errors import SceneError

SOURCES = [Path(__file__).with_name(name) for name in ("bond_family.cc", "bond_tangent.cc", "contact.cc")]
HEADERS = [Path(__file__).with_name("bond_common.h")]
# kernel -> dtype -> (XLA target name, the library's symbol)
KERNELS = {
    "bond_family": {"float64": ("pdjax_bond_family_f64", "PdjaxBondFamilyF64"),
                    "float32": ("pdjax_bond_family_f32", "PdjaxBondFamilyF32")},
    "bond_tangent": {"float64": ("pdjax_bond_tangent_f64", "PdjaxBondTangentF64"),
                     "float32": ("pdjax_bond_tangent_f32", "PdjaxBondTangentF32")},
    "bond_adjoint": {"float64": ("pdjax_bond_adjoint_f64", "PdjaxBondAdjointF64"),
                     "float32": ("pdjax_bond_adjoint_f32", "PdjaxBondAdjointF32")},
    "contact": {"float64": ("pdjax_contact_f64", "PdjaxContactF64"),
                "float32": ("pdjax_contact_f32", "PdjaxContactF32")},
}


def target(kernel: str, dtype: str) -> str:
    """The XLA FFI target name of ``kernel`` ("bond_family" or "contact") for ``dtype``."""
    return KERNELS[kernel][dtype][0]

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
    sources = [src.read_bytes() for src in SOURCES + HEADERS]
    for part in (*sources, " ".join(FLAGS).encode(), jaxlib.__version__.encode(), cxx.encode(),
                 platform.machine().encode(), sys.platform.encode(), _cpu().encode()):
        key.update(part)
    root = cache.directory()
    root = Path(tempfile.gettempdir()) / f"pdjax-native-{os.getuid()}" if root is None else root / "native"
    return root / f"kernels-{key.hexdigest()[:16]}.so"


def _build(cxx: str, out: Path) -> str | None:
    """Compile the kernels to ``out``, one source per process (they build side by side), then link;
    written apart and renamed, so parallel builds cannot clash."""
    import jax

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
    objects = [out.with_name(f"{out.stem}-{src.stem}.{os.getpid()}.o") for src in SOURCES]
    compile_ = [[cxx, *FLAGS, f"-I{jax.ffi.include_dir()}", "-c", str(src), "-o", str(obj)]
                for src, obj in zip(SOURCES, objects)]
    try:
        jobs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for cmd in compile_]
        said = [job.communicate(timeout=300)[1] for job in jobs]
        errors = [text if job.returncode else None for job, text in zip(jobs, said)]
        if not any(errors):
            link = subprocess.run([cxx, *FLAGS, *map(str, objects), "-o", str(tmp)], capture_output=True, text=True,
                                  timeout=300)
            errors = [link.stderr if link.returncode else None]
    except (OSError, subprocess.SubprocessError) as e:
        return f"{Path(cxx).name} could not run ({e})"
    finally:
        for obj in objects:
            obj.unlink(missing_ok=True)
    failed = next((e for e in errors if e), None)
    if failed is not None:
        first = next((ln for ln in failed.splitlines() if "error" in ln), failed.strip()[:200])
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
            print(f"pdjax: building the compiled kernels with {Path(cxx).name} (once for this machine and "
                  "jaxlib, about 20 s)", file=sys.stderr, flush=True)
            why = _build(cxx, path)
            if why is not None:
                return why
        lib = ctypes.CDLL(str(path))
        import jax

        for dtypes in KERNELS.values():
            for name, symbol in dtypes.values():
                jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, symbol)), platform="cpu")
    except Exception as e:  # noqa: BLE001 - any failure here means: run the JAX kernel instead
        return f"{type(e).__name__}: {e}".splitlines()[0]
    _state["library"] = lib
    return None


def available() -> bool:
    return load() is None


_said: set = set()


def choose(field: str, requested: str, *, used: bool, one_material: bool) -> str:
    """The kernel a scene's ``run.<field>`` (auto, compiled or jax) gets: "compiled" or "jax".

    The compiled kernels run on CPUs, for one material (per-pair tables use the JAX kernels); auto
    falls back to the JAX kernel where they do not apply, and says so in one line where they could not
    be built.  An explicit "compiled" that cannot run is a SceneError naming the field.  ``used``: the
    scene has the term at all (else "jax", which then costs nothing)."""
    import jax

    if requested == "jax" or not used:
        return "jax"
    if jax.default_backend() != "cpu":
        why = f"they run on CPUs, and JAX's default device is {jax.default_backend()}"
    elif not one_material:
        why = "they take one material, and this scene has per-pair coefficients ([[pair]] or [[types]])"
    else:
        why = load()
        if why is None:
            return "compiled"
        if requested == "auto" and why not in _said:
            _said.add(why)
            print(f"pdjax: the compiled kernels are not available ({why}); running the JAX kernels", file=sys.stderr)
    if requested == "compiled":
        raise SceneError(f'scene field run.{field} = "compiled": {why}; set run.{field} = "jax" or "auto"')
    return "jax"
