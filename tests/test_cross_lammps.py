"""pdjax against LAMMPS on the same input scripts (float64): LAMMPS compatibility, parts 2 and 3.

Scenes: ``pdjax/validation/scripts/in.lammps-example`` (LAMMPS's ``examples/peri/in.peri.pmb``, 1000 steps,
alpha = 0.25) and ``pdjax/validation/scripts/in.plate-alpha0`` (clamped plate, sphere at 300 m/s, alpha = 0, 600
steps).  Each is run once per module (fixtures) by :func:`pdjax.validation.compare.study`: LAMMPS with
1 thread (the reference, with bond counts), 2 threads and 1 thread with a 1e-18 m jitter (the
round-off spread), and pdjax.  ``python -m pdjax.validation.report`` prints the same numbers as a table
(``docs/validation.md``).  Runtime about 1.5 to 2 minutes on 2 cores.

Numbers quoted below were measured with LAMMPS 22 Jul 2025 and pdjax 0.1.0 on this repository's
engine as of this file; the full-run tolerances are ``max(4 x spread, floor)``
(:func:`pdjax.validation.compare.tolerance`), recomputed from the spread runs at every test run.
"""

from __future__ import annotations

import numpy as np
import pytest

from pdjax.validation import compare as C  # first: sets OMP_WAIT_POLICY before LAMMPS loads OpenMP
from pdjax.validation.lammps_run import lammps_available
from pdjax.validation.report import scenes

pytestmark = [pytest.mark.slow,  # every test shares LAMMPS and pdjax runs of several minutes
              pytest.mark.skipif(not lammps_available(),
                                 reason="LAMMPS (Python module with the PERI package) is not installed")]

SPEC = {s.name: s for s in scenes()}

@pytest.fixture(scope="module")
def example() -> C.Study:
    return C.study(SPEC["lammps-example"])


@pytest.fixture(scope="module")
def plate() -> C.Study:
    return C.study(SPEC["plate-alpha0"])


@pytest.fixture(scope="module")
def block() -> C.Study:
    """A block crushed by a plane indenter (fix indent plane), bottom layer held, brittle material."""
    return C.study(SPEC["block-plane"])


@pytest.fixture(params=["example", "plate", "block"])
def st(request) -> C.Study:
    return request.getfixturevalue(request.param)


# --------------------------------------------------------------------------------------------------
# counts and the steps before the first break
# --------------------------------------------------------------------------------------------------


def test_counts(st):
    """Node count, bond-end count and every node's bond count equal LAMMPS's (3487 nodes and 335966
    bond ends for the example, 2205 and 186306 for the plate)."""
    t = st.candidates["pdjax"][0]
    lmp = C.align(t, st.lammps)  # raises if a lattice point is in one code only
    assert t.n_nodes == lmp.n_nodes
    assert int(t.bond_count.sum()) == int(lmp.bond_count.sum())
    np.testing.assert_array_equal(t.bond_count, lmp.bond_count)


def test_early_steps_example(example):
    """u and v every 10 steps until the first break (step 93), pdjax vs LAMMPS.

    The issue's 1e-8 holds at every step: 1.9e-9 (u) and 1.3e-9 (v) at step 10, 5.2e-11 and 3.3e-10
    at step 50 (tests/test_lammps_example.py measures the same).  It needs pdjax's float64 path to
    compute as LAMMPS does, in absolute positions and with LAMMPS's stretch dead-band (``dr = 0`` if
    ``|dr| < 2.2204e-16`` m): without the dead-band the displacement front (|u| ~ 1e-15 m at step 10)
    differed by ~1 % and steps 10-30 missed 1e-8 (1.0e-7 at step 10).
    """
    d = example.candidates["pdjax"][1]
    steps = C.steps_until_break(example.lammps)
    assert steps == list(range(10, 100, 10))
    for s in steps:
        du, dv = d.fields[s]
        assert du <= C.EARLY_BOUND and dv <= C.EARLY_BOUND, (s, du, dv)


def test_early_steps_plate(plate):
    """u and v at steps 10 and 20 (first break at step 22): 6.8e-11 / 2.0e-10 and 6.1e-12 / 2.8e-11,
    far inside 1e-8 (the indenter at 300 m/s drives large displacements at once, so the dead-band
    front matters less than in the example)."""
    d = plate.candidates["pdjax"][1]
    steps = C.steps_until_break(plate.lammps)
    assert steps == [10, 20]
    for s in steps:
        assert max(d.fields[s]) <= C.EARLY_BOUND, (s, d.fields[s])


def test_first_break(st):
    """The first break is at the same step in both codes, at the same nodes with the same damage
    (to 1e-12): step 93, 5 nodes for the example; step 22, 5 nodes for the plate.  LAMMPS exposes no
    bond list, so equal per-node damage (broken partner-volume fraction) stands for "the same bonds"."""
    pb, lb = st.pdjax_break["pdjax"], st.lammps_break
    assert lb.step > 0
    assert pb.step == lb.step
    np.testing.assert_array_equal(pb.keys, lb.keys)
    np.testing.assert_allclose(pb.damage, lb.damage, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------------
# the round-off spread
# --------------------------------------------------------------------------------------------------


def test_spread_runs(st):
    """The two spread runs measure round-off, and the threads run alone would under-estimate it.

    1 vs 2 OpenMP threads: bit-identical to LAMMPS serial before the first break (the per-atom bond sums
    do not depend on the thread count), drifting apart only later (ke 6.8e-8 at step 1000 of the
    example, 7.2e-7 at step 600 of the plate).  The 1e-18 m jitter: ~1e-9..1e-11 from step 10 on (ke
    5.5e-7 and 1.7e-6 at the end), the size of pdjax's own early differences.
    """
    thr, jit = st.spread["threads"], st.spread["jitter"]
    early = C.steps_until_break(st.lammps)
    for s in early:
        assert thr.fields[s] == (0.0, 0.0)
        assert max(jit.fields[s]) < C.EARLY_BOUND
    assert any(max(jit.fields[s]) > 0.0 for s in early)  # (the block is at rest until the plane arrives)
    last = max(thr.thermo["ke"])
    assert thr.thermo["ke"][last] > 0 and jit.thermo["ke"][last] > 0


# --------------------------------------------------------------------------------------------------
# the full runs, against the spread-derived tolerances
# --------------------------------------------------------------------------------------------------


def _thermo_failures(st: C.Study, label: str) -> list:
    d = st.candidates[label][1]
    out = []
    for key in ("ke", "press_v"):
        for s, diff in sorted(d.thermo[key].items()):
            tol = st.thermo_tolerance(key, s)
            if not diff <= tol:
                out.append((key, s, f"{diff:.3g}", f"tol {tol:.3g}"))
    return out


def _final_failures(st: C.Study, label: str) -> list:
    d, n = st.candidates[label][1], st.n_nodes
    checks = [
        ("hist", d.hist, C.tolerance("hist", st.spread_of(lambda x: x.hist), n_nodes=n)),
        ("perforation_radius", d.perforation_radius,
         C.tolerance("perforation_radius", st.spread_of(lambda x: x.perforation_radius), n_nodes=n,
                     spacing=st.lammps.spacing, radius=d.metrics_b["perforation_radius"])),
        ("ejected_fraction", d.ejected_fraction,
         C.tolerance("ejected_fraction", st.spread_of(lambda x: x.ejected_fraction), n_nodes=n)),
    ]
    return [(q, v, tol) for q, v, tol in checks if not v <= tol]


def test_thermo_example(example):
    """ke and press x box volume at every 100 steps of the example against max(4 x spread, 2e-8).

    Measured (pdjax, spread threads / jitter): ke 2.6e-11 at step 100 ... 2.5e-8 (700), 2.2e-6 (900),
    1.9e-5 to 2.0e-5 (1000; it moved with unrelated engine edits) against spreads 6.8e-8 / 5.5e-7 at
    step 1000 (tolerance 2.2e-6): fails at steps 700-1000.
    press x V differs as ke does (the virial agrees better).  The raw thermo press differs by 1.5 % at
    step 1000, all of it the box volume (LAMMPS keeps the box of its last re-neighbouring).
    """
    assert not _thermo_failures(example, "pdjax")


def test_thermo_plate(plate):
    """ke and press x box volume at every 100 steps of the plate: largest 2.4e-6 at step 600 against
    spreads 7.2e-7 (threads) / 1.7e-6 (jitter), tolerance 6.7e-6."""
    assert not _thermo_failures(plate, "pdjax")


def test_final_state(st):
    """Damage histogram (10 bins), perforation radius and ejected fraction after the full run.

    Equal in both codes on both scenes (histogram L1/N 0 against the floor 2/N; radius 2.130 mm
    (example) and 2.343 mm (plate), ejected fraction 0.00344 and 0.1238, differences 0), although 68
    nodes of the example end with another damage value (within the same bins) when the spread runs
    have 0 such nodes.
    """
    assert not _final_failures(st, "pdjax")
