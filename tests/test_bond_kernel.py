"""The compiled bond-family kernel (`pdjax.terms.bond_kernel`, pdjax/native/bond_family.cc) against the
JAX kernel it replaces (`integrator.reference_family`), on the real scenes.

- one force call mid-impact (bonds broken, debris in contact) on the full calibration plate and on the
  reduced one, in every variant a scene can ask for: LAMMPS's arithmetic and the displacement form,
  sharp, smooth and no breaking, with and without Eq. 8's s0 history and contact, float64 and float32:
  forces to round-off, the bonds broken the same, s0 and the smooth history to round-off;
- whole trajectories to round-off until the first bond breaks;
- vmap equals separate calls (the derivatives are tests/test_bond_tangent.py's);
- a scene chooses the kernel (run.bond_kernel); where the compiled one cannot run, auto says so in one
  line and runs the JAX kernel, and an explicit "compiled" is refused naming the field.
"""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pdjax
from pdjax import integrator, native
from pdjax.runner import Runner
from pdjax.scene import SceneError
from pdjax.terms import bond_kernel
from scenes import SMALL_PLATE

REDUCED = SMALL_PLATE
CALIBRATION = ["material.alpha=0.25", "indenter.velocity=[0,-200,0]"]

pytestmark = pytest.mark.skipif(not native.available(), reason=f"compiled kernel not built: {native.load()}")


def _mid_impact(sets, steps):
    """(config, model, params, state) after ``steps`` steps of plate-impact with ``sets``, JAX kernel."""
    sim = pdjax.setup(pdjax.load_scene("plate-impact", sets + ["run.bond_kernel=jax", "run.contact_kernel=jax"]))
    runner = Runner(sim.model, sim.config, sim.params, sim.initial_velocities, n_nodes=sim.n_nodes)
    state = runner.advance(runner.start(), steps)
    return runner.config, sim.model, sim.params, state


def _both(cfg, model, p, state):
    """The two kernels' (f, bonds) for the force call of the step after ``state``."""
    step = state.step + 1
    ref = jax.jit(integrator.reference_family(cfg.replace(bond_kernel="jax")))
    fast = jax.jit(integrator.family_forces(cfg.replace(bond_kernel="compiled")))
    return ref(model, p, state.u, state.bonds, step), fast(model, p, state.u, state.bonds, step)


def _assert_same_call(a, b, rtol):
    (fa, ba), (fb, bb) = a, b
    fa, fb = np.asarray(fa), np.asarray(fb)
    scale = np.max(np.abs(fa))
    assert scale > 0
    assert np.max(np.abs(fa - fb)) <= rtol * scale
    assert jax.tree.structure(ba) == jax.tree.structure(bb)
    for x, y in zip(jax.tree.leaves(ba), jax.tree.leaves(bb)):
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype == bool:
            np.testing.assert_array_equal(x, y)  # the same bonds broken
        else:  # stretches differ by round-off of r - r0 (XLA may fuse into FMAs): scale by the field's size
            typical = float(np.median(np.abs(x[x != 0])))
            np.testing.assert_allclose(y, x, rtol=rtol, atol=10 * rtol * typical)


VARIANTS = {
    "sharp alpha 0.25": [],
    "sharp alpha 0": ["material.alpha=0"],
    "smooth": ["damage.model=smooth", "damage.width=0.3"],
    "smooth alpha 0": ["damage.model=smooth", "material.alpha=0"],
    "no breakage": ["terms.breakage=false"],
    "no contact": ["terms.contact=false"],
    "displacement arithmetic": ["run.arithmetic=displacement"],
    "float32": ["run.dtype=float32"],
    "float32 smooth": ["run.dtype=float32", "damage.model=smooth"],
}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_one_force_call_matches_the_jax_kernel(variant):
    sets = REDUCED + CALIBRATION + VARIANTS[variant]
    cfg, model, p, state = _mid_impact(sets, 60)
    broken = int(np.sum(np.asarray(model.family.mask) & ~np.asarray(integrator.live_bonds(cfg, state, model, p) > 0.5)))
    if cfg.breakage:
        assert broken > 0  # mid-impact: the break test and Eq. 8 act on broken bonds too
    rtol = 1e-5 if cfg.dtype == "float32" else 1e-12
    _assert_same_call(*_both(cfg, model, p, state), rtol)


@pytest.mark.slow
def test_one_force_call_on_the_full_calibration_plate():
    cfg, model, p, state = _mid_impact(CALIBRATION, 150)
    assert cfg.contact and int(state.contact.builds) > 0
    _assert_same_call(*_both(cfg, model, p, state), 1e-12)


def test_lammps_example_force_call():
    sim = pdjax.setup(pdjax.load_scene("lammps-example", ["run.bond_kernel=jax"]))
    runner = Runner(sim.model, sim.config, sim.params, sim.initial_velocities, n_nodes=sim.n_nodes)
    state = runner.advance(runner.start(), 40)
    _assert_same_call(*_both(runner.config, sim.model, sim.params, state), 1e-12)


def test_trajectory_is_the_jax_kernels_until_the_first_break():
    sets = REDUCED + CALIBRATION
    runs = {}
    for kernel in ("jax", "compiled"):
        sim = pdjax.setup(pdjax.load_scene("plate-impact", sets + [f"run.bond_kernel={kernel}"]))
        assert sim.config.bond_kernel == kernel
        runner = Runner(sim.model, sim.config, sim.params, sim.initial_velocities, n_nodes=sim.n_nodes)
        state, frames = runner.start(), []
        while not frames or frames[-1][1] == 0:
            state = runner.advance(state, 5)
            intact = np.asarray(state.bonds.intact)
            frames.append((np.asarray(state.u), int(np.sum(np.asarray(sim.model.family.mask) & ~intact))))
        runs[kernel] = frames
    ref, fast = runs["jax"], runs["compiled"]
    assert len(ref) == len(fast) and len(ref) > 2  # the first bond breaks in the same 5 steps
    for (ua, _), (ub, _) in zip(ref[:-1], fast[:-1]):
        assert np.max(np.abs(ua)) > 0
        assert np.max(np.abs(ua - ub)) <= 1e-12 * np.max(np.abs(ua))


def test_vmap_equals_separate_calls():
    cfg, model, p, state = _mid_impact(REDUCED + CALIBRATION, 60)
    fast = integrator.family_forces(cfg.replace(bond_kernel="compiled"))
    s00 = jnp.asarray([0.005, 0.00627, 0.008])
    call = lambda s: fast(model, p._replace(s00=s), state.u, state.bonds, state.step + 1)  # noqa: E731
    batched = jax.jit(jax.vmap(call))(s00)
    for k in range(3):
        one = jax.jit(call)(s00[k])
        for x, y in zip(jax.tree.leaves(one), jax.tree.leaves(batched)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y)[k])


def test_auto_takes_the_compiled_kernel_where_it_runs():
    sim = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED))
    assert sim.scene.run.bond_kernel == "auto" and sim.config.bond_kernel == "compiled"


def _two_types(kernel):
    raw = dict(pdjax.load_scene("plate-impact", REDUCED).raw)
    raw["run"] = dict(raw["run"], bond_kernel=kernel)
    raw["types"] = [{"shape": "block", "bounds": [-1.0, 1.0, -0.001, 1.0, -1.0, 1.0], "type": 2}]
    m = raw["material"]
    raw["pair"] = [{"types": [1, 2], "micromodulus": m["micromodulus"], "horizon": m["horizon"], "s00": 0.005}]
    return pdjax.scene.scene_from_dict(raw)


def test_per_pair_coefficients_take_the_jax_kernel():
    assert pdjax.setup(_two_types("auto")).config.bond_kernel == "jax"
    with pytest.raises(SceneError, match=r'run.bond_kernel = "compiled": they take one material'):
        pdjax.setup(_two_types("compiled"))


def test_without_the_compiled_kernel_auto_says_so_once_and_runs_jax():
    code = ("import jax; jax.config.update('jax_enable_x64', True); import pdjax\n"
            "for _ in range(2):\n"
            "    sim = pdjax.setup(pdjax.load_scene('plate-impact', ['target.radius=0.004', 'clamp.0.radius=0.003']))\n"
            "print(sim.config.bond_kernel, sim.config.contact_kernel)\n"
            "try:\n"
            "    pdjax.setup(pdjax.load_scene('plate-impact', ['run.bond_kernel=compiled']))\n"
            "except pdjax.scene.SceneError as e:\n"
            "    print(e)\n")
    env = dict(__import__("os").environ, PDJAX_NATIVE="off")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stderr.splitlines() if "compiled" in ln]
    assert lines == ["pdjax: the compiled kernels are not available (PDJAX_NATIVE=off); running the JAX kernels"]
    out = done.stdout.splitlines()
    assert out[0] == "jax jax"
    assert out[1] == ('scene field run.bond_kernel = "compiled": PDJAX_NATIVE=off; set run.bond_kernel = "jax" '
                      'or "auto"')


def test_a_failed_build_names_the_compiler_error(tmp_path, monkeypatch):
    bad = tmp_path / "broken.cc"
    bad.write_text("this is not C++\n")
    monkeypatch.setattr(native, "SOURCES", [bad])
    why = native._build(native.compiler(), tmp_path / "out.so")
    assert why is not None and why.startswith("g++ failed:" if "g++" in native.compiler() else "") and "error" in why
    assert "\n" not in why and not (tmp_path / "out.so").exists()


def test_mode_of_follows_the_config():
    cfg = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED)).config
    assert bond_kernel.mode_of(cfg) == "sharp"
    assert bond_kernel.mode_of(cfg.replace(damage="smooth")) == "smooth"
    assert bond_kernel.mode_of(cfg.replace(breakage=False)) == "unbreakable"
