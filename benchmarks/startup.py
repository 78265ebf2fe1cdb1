"""Where the time before the first step of ``pdjax run`` goes, cold (empty caches) and warm.

    python benchmarks/startup.py [SCENE] [--set key=value ...]

Runs ``pdjax run SCENE --set run.steps=1`` three times as separate processes, each with the same
fresh cache directory (``PDJAX_CACHE_DIR``): the first is a first-ever launch, the next two find the
time-step limit on disk, and the compiled programs too in the set of launches with XLA's persistent
compilation cache on (``PDJAX_XLA_CACHE=on``, the default; see `pdjax.cache`).  Prints the launch-to-first-step time each reports
and the whole process's wall time, and, in-process, the phases of one cold start (imports, set-up,
time-step limit, initial state, compilation of a chunk).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def launches(scene: str, sets: list[str], cache: Path, n: int = 3, xla: str = "on") -> list[tuple[float, float]]:
    env = dict(os.environ, PDJAX_CACHE_DIR=str(cache), PDJAX_XLA_CACHE=xla)
    out = []
    for _ in range(n):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            args = ["pdjax", "run", scene, "--no-progress", "--set", "run.steps=1", "-o", str(Path(tmp) / "o.h5")]
            for s in sets:
                args += ["--set", s]
            r = subprocess.run(args, capture_output=True, text=True, env=env)
            wall = time.perf_counter() - t0
        if r.returncode != 0:
            raise RuntimeError(r.stderr[-2000:])
        first = float(re.search(r"first step ([\d.]+) s after launch", r.stdout).group(1))
        out.append((first, wall))
    return out


PHASES = r"""
import time, sys
t0 = time.perf_counter()
import pdjax
from pdjax import integrator, stability
pdjax.enable_x64()
t1 = time.perf_counter()
scene = pdjax.load_scene(sys.argv[1], sys.argv[2:])
sim = pdjax.setup(scene)
t2 = time.perf_counter()
lim = stability.step_limits(sim.model, sim.params, sim.config.indenter)
t3 = time.perf_counter()
st = integrator.initial_state(sim.model, sim.config, sim.params)
st.u.block_until_ready()
t4 = time.perf_counter()
integrator.make_chunk(sim.config, scene.run.output_every).lower(st, sim.model, sim.params).compile()
t5 = time.perf_counter()
print(f"PHASES imports {t1-t0:.2f} setup {t2-t1:.2f} limits {t3-t2:.2f} initial {t4-t3:.2f} compile {t5-t4:.2f}")
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default="plate-impact")
    ap.add_argument("--set", action="append", default=[], dest="sets")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, PDJAX_CACHE_DIR=str(Path(cache) / "phases"))
        r = subprocess.run([sys.executable, "-c", PHASES, args.scene, *args.sets], capture_output=True, text=True,
                           env=env)
        if r.returncode != 0:
            raise RuntimeError(r.stderr[-2000:])
        print("cold start, in-process:", r.stdout.split("PHASES ", 1)[1].strip(), "(s)")
        for xla in ("on", "off"):  # the default, and without XLA's persistent compilation cache (pdjax.cache)
            for k, (first, wall) in enumerate(launches(args.scene, args.sets, Path(cache) / f"runs-{xla}", xla=xla)):
                print(f"PDJAX_XLA_CACHE={xla}, launch {k + 1} ({'cold' if k == 0 else 'warm'} caches): first step "
                      f"{first:.1f} s after launch, process {wall:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
