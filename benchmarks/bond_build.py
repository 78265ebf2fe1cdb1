"""Bond-family build time and peak memory for a fine plate (lattice 0.000125, 4x the default resolution).

    python benchmarks/bond_build.py [--spacing 0.000125] [--radius 0.01]

The build must stay O(N * bonds per node): it prints nodes, bond ends, seconds and the peak resident
memory of the process.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time

import numpy as np

import pdjax
from pdjax.bonds import build_family
from pdjax.lattice import Region, fill

pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--spacing", type=float, default=0.000125)
    ap.add_argument("--radius", type=float, default=0.008)
    ap.add_argument("--thickness", type=float, default=0.002)
    args = ap.parse_args()
    a = args.spacing
    t0 = time.perf_counter()
    x0 = fill(Region(shape="cylinder", axis="y", center=(0.0, 0.0), radius=args.radius, lo=-args.thickness, hi=0.0), a)
    t1 = time.perf_counter()
    fam = build_family(x0, np.full(len(x0), a**3), 3.0002 * a, a)
    n_ends = fam.n_bond_ends
    t2 = time.perf_counter()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print(f"{len(x0)} nodes, {n_ends} bond ends ({n_ends / len(x0):.2f} per node), slots {fam.nbr.shape}")
    print(f"lattice fill {t1 - t0:.2f} s, bond family {t2 - t1:.2f} s, peak RSS {peak:.2f} GB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
