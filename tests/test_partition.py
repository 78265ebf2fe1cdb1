"""One plate over devices (issue 12, item 2): its nodes split over 2 CPU devices give the trajectory,
the output, the forward's outcome and its gradient of the same plate on one device.

The devices are forced host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=2``), set
before JAX starts, so the checks run in a subprocess.  float64 throughout but for one float32 run.

Tolerances, and why: the split run is the same per-node program; only the sums to scalars (the
indenter's total force, energies, the rebuild test's maximum) are reduced across devices, in another
order.  The positions, velocities and bonds therefore come out bit for bit equal (asserted, since
any difference there would mean a step that is not the same program); scalars built from
cross-device sums are allowed 1e-12 relative (float64) and 1e-5 (float32), what a reordered sum
of a few thousand terms can change.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import pdjax
from pdjax import partition
from pdjax.devices import pick
from scenes import SMALL_PLATE

pytestmark = pytest.mark.slow  # minutes: the whole module runs the full plate or a calibration

CHECK = textwrap.dedent("""
    import json, os, sys, time
    import h5py, jax, jax.numpy as jnp, numpy as np
    import pdjax
    from pdjax import partition
    from pdjax.forward import make_forward
    from pdjax.lammps import load_lammps_script

    assert len(jax.devices()) == 2, jax.devices()
    report = {}

    def rel(x, y):
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        return float(np.max(np.abs(x - y)) / max(float(np.max(np.abs(x))), 1e-300))

    def compare_runs(name, sim, tmp):
        t0 = time.perf_counter()
        split = partition.split(sim, "auto")
        res = [pdjax.run(s, output=os.path.join(tmp, f"{name}-{k}.h5"), progress=False, log=None)
               for k, s in (("one", sim), ("two", split))]
        n = sim.n_nodes
        a, b = res[0].state, res[1].state
        frames = []
        with h5py.File(res[0].path) as fa, h5py.File(res[1].path) as fb:
            for part in ("position", "velocity", "damage"):
                x, y = fa[f"particles/target/{part}/value"][()], fb[f"particles/target/{part}/value"][()]
                frames.append(x.shape == y.shape and bool(np.array_equal(x, y)))
            obs = {k: rel(fa[f"observables/{k}/value"][()], fb[f"observables/{k}/value"][()])
                   for k in fa["observables"]}
        report[name] = {
            "nodes": n, "total": split.config.parallel.nodes.total, "padded_u": int(b.u.shape[1]),
            "u_equal": bool(np.array_equal(np.asarray(a.u), np.asarray(b.u)[:, :n])),
            "v_equal": bool(np.array_equal(np.asarray(a.v), np.asarray(b.v)[:, :n])),
            "bonds_equal": bool(np.array_equal(np.asarray(a.bonds.intact), np.asarray(b.bonds.intact)[:n])),
            "padding_still": float(np.max(np.abs(np.asarray(b.u)[:, n:]), initial=0.0)),
            "frames_equal": frames, "observables": obs, "metrics": [res[0].metrics, res[1].metrics],
            "builds": [res[0].contact_builds, res[1].contact_builds], "sharding": [str(x) for x in b.u.sharding.spec],
            "broken": int(np.asarray(res[0].observables["broken_bonds"])), "seconds": time.perf_counter() - t0,
        }

    tmp = sys.argv[1]
    # a split plate runs the JAX kernels (the compiled ones run on one device): both runs take them
    plate = ["target.radius=0.006", "clamp.0.radius=0.005", "material.alpha=0.25", "run.steps=200",
             "run.output_every=50", "run.contact_kernel=jax", "run.bond_kernel=jax"]
    compare_runs("plate", pdjax.setup(pdjax.load_scene("plate-impact", plate)), tmp)
    compare_runs("plate32", pdjax.setup(pdjax.load_scene("plate-impact", plate[:3] + plate[-2:] + [
        "run.steps=100", "run.dtype=float32", "run.arithmetic=displacement"])), tmp)
    # LAMMPS's notched block (three types, no bonds across the notch, a velocity ramp), cut to 2240 nodes
    deck = open(os.path.join(os.path.dirname(pdjax.__file__), "..", "tests", "data", "in.notched-block")).read()
    for full, cut in (("31.5*", "15.5*"), ("39.5*", "19.5*"), ("24.5*", "6.5*"), ("10*${h}", "6*${h}")):
        assert full in deck, full
        deck = deck.replace(full, cut)
    with open(os.path.join(tmp, "in.notched"), "w") as f:
        f.write(deck)
    compare_runs("notched", pdjax.setup(load_lammps_script(os.path.join(tmp, "in.notched"), ["run.steps=100"])), tmp)

    # the pure forward and its gradient, smooth damage
    sim = pdjax.setup(pdjax.load_scene("plate-impact", ["target.radius=0.004", "clamp.0.radius=0.003",
                                                        "material.alpha=0.25", "damage.model=smooth",
                                                        "damage.width=0.3", "run.contact_kernel=jax",
                                                        "run.bond_kernel=jax"]))  # the split's kernels
    theta = {"s00": 0.006, "alpha": 0.25}
    t0 = time.perf_counter()
    fwds = [make_forward(s, steps=60, chunk=10).sized_for([{}]) for s in (sim, partition.split(sim, "auto"))]
    def loss(f):  # one compiled program gives the outcome and the gradient
        def value(t):
            out = f(t)
            return out.perforation_radius + 1e-3 * out.absorbed_energy, out
        return jax.value_and_grad(value, has_aux=True)

    outs, grads = zip(*[(v[0][1], v[1]) for v in (loss(f)(theta) for f in fwds)])
    report["forward"] = {f: rel(x, y) if np.shape(x) == np.shape(y) else "shape"
                         for f, x, y in zip(outs[0]._fields, outs[0], outs[1])}
    report["grad"] = {k: [float(grads[0][k]), float(grads[1][k])] for k in theta}
    report["forward seconds"] = time.perf_counter() - t0
    print("REPORT " + json.dumps(report))
""")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_ENABLE_X64="1")
    tmp = tmp_path_factory.mktemp("partition")
    proc = subprocess.run([sys.executable, "-c", CHECK, str(tmp)], env=env, capture_output=True, text=True,
                          timeout=1200)
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("REPORT ")][-1]
    return json.loads(line[len("REPORT "):])


@pytest.mark.parametrize("case, scalar_tol", [("plate", 1e-12), ("plate32", 1e-5), ("notched", 1e-12)])
def test_a_split_run_is_the_one_device_run(report, case, scalar_tol):
    """pdjax.run on the plate (sharp, alpha 0.25, contact, 2205 nodes: one padding node), the same plate
    in float32, and LAMMPS's notched block cut to 2240 nodes (three types, a velocity ramp, no padding)."""
    r = report[case]
    assert r["sharding"] == ["None", "pdjax_nodes"]
    assert r["total"] == r["nodes"] + {"plate": 1, "plate32": 1, "notched": 0}[case] == r["padded_u"]
    assert r["u_equal"] and r["v_equal"] and r["bonds_equal"], r
    assert r["frames_equal"] == [True, True, True]  # the output holds the real nodes, bit for bit
    assert r["padding_still"] == 0.0
    assert r["builds"][0] == r["builds"][1]
    assert r["metrics"][0] == r["metrics"][1]
    worst = max(r["observables"].items(), key=lambda kv: kv[1])
    assert worst[1] <= scalar_tol, worst
    assert r["broken"] > 0  # the runs break bonds: the comparison covers breaking (and contact on the plate)


def test_a_split_forward_and_its_gradient_are_the_one_device_ones(report):
    """The smooth forward, 60 steps (985 nodes, padded to 986): every Outcome field to 1e-12 relative
    (sums over the nodes are reduced in another order), and the gradient of radius + energy alike."""
    fwd = report["forward"]
    assert all(v != "shape" for v in fwd.values()), fwd
    assert max(fwd.values()) <= 1e-12, fwd
    for k, (a, b) in report["grad"].items():
        assert a != 0.0 and abs(a - b) <= 1e-12 * abs(a), (k, a, b)


def test_padding_nodes_are_inert():
    sim = pdjax.setup(pdjax.load_scene("plate-impact", SMALL_PLATE))
    n = sim.n_nodes
    m = partition.pad_model(sim.model, n + 3)
    fam = m.family
    assert m.n == n + 3 and fam.nbr.shape == (n + 3, sim.model.family.nbr.shape[1])
    assert not np.asarray(fam.mask)[n:].any()  # no bonds
    np.testing.assert_array_equal(np.asarray(fam.nbr)[n:], np.arange(n, n + 3)[:, None] * np.ones_like(fam.nbr[n:]))
    assert np.all(np.asarray(m.volume)[n:] == 0) and np.all(np.asarray(m.free)[n:] == 0)
    x = np.asarray(m.x0)
    body_hi = x[:, :n].max(axis=1)
    assert np.all(x[:, n:] > body_hi[:, None] + 5 * m.horizon)  # beyond the body, apart from each other
    assert np.min(np.diff(x[0, n:])) >= 5 * m.horizon
    np.testing.assert_array_equal(np.asarray(m.x0)[:, :n], np.asarray(sim.model.x0))
    assert partition.pad_model(sim.model, n) is sim.model
    with pytest.raises(ValueError, match="below the model's"):
        partition.pad_model(sim.model, n - 1)


def test_one_device_is_no_split_and_bad_requests_are_named():
    sim = pdjax.setup(pdjax.load_scene("plate-impact", SMALL_PLATE))
    assert partition.split(sim, None) is sim
    assert partition.split(sim, "auto") is sim  # this process has one CPU device
    assert pick("1") is None and pick("all") is None
    with pytest.raises(ValueError, match="has 1 cpu device.*xla_force_host_platform_device_count=2"):
        pick("2")
    with pytest.raises(ValueError, match=r"devices = 'two': must be a whole number >= 1 or 'all'"):
        pick("two")
    with pytest.raises(ValueError, match="devices = 0: must be >= 1"):
        pick(0)


def test_run_devices_flag_errors_name_the_fix(capsys):
    from pdjax.cli import main

    assert main(["run", "--devices", "4", "--no-progress", "--set", "target.radius=0.004",
                 "--set", "clamp.0.radius=0.003", "-o", os.devnull]) == 2
    err = capsys.readouterr().err
    assert "--devices: devices = 4: this process has 1 cpu device(s)" in err
    assert "XLA_FLAGS=--xla_force_host_platform_device_count=4" in err
