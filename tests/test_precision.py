"""Importing pdjax leaves JAX's 64-bit switch alone; a float64 scene set up in 32-bit mode stops with a
SceneError that says what to do, and runs after `pdjax.enable_x64`.  JAX's configuration is process-wide
(and conftest switches 64-bit mode on for the tests), so the checks run in a fresh interpreter."""

import os
import subprocess
import sys
import textwrap

CHECK = textwrap.dedent("""
    import jax
    import pdjax
    from pdjax.forward import make_forward

    assert jax.config.jax_enable_x64 is False, "import pdjax switched 64-bit mode on"
    scene = pdjax.load_scene("lammps-example", ["run.steps=3", "run.output_every=3"])
    for make in (lambda: pdjax.setup(scene),
                 lambda: pdjax.setup(pdjax.load_scene("lammps-example", ["run.dtype=float32"]))):
        try:
            make()
        except pdjax.SceneError as e:
            print("ERROR " + str(e))
        else:
            raise AssertionError("a 32-bit set-up that needs 64-bit mode did not raise")
    lone = pdjax.setup(pdjax.load_scene("lammps-example", ["run.steps=3", "run.output_every=3", "run.dtype=float32",
                                                            "terms.contact=false"]))
    assert lone.model.x0.dtype == jax.numpy.float32

    pdjax.enable_x64()
    assert jax.config.jax_enable_x64 is True
    sim = pdjax.setup(scene)
    assert sim.model.x0.dtype == jax.numpy.float64 and sim.params.indenter_velocity.dtype == jax.numpy.float64
    res = pdjax.run(sim, progress=False, log=None)
    assert res.state.u.dtype == jax.numpy.float64 and int(res.state.step) == 3
    jax.config.update("jax_enable_x64", False)  # the differentiable forward checks too
    try:
        make_forward(sim, steps=3)
    except pdjax.SceneError as e:
        print("ERROR " + str(e))
    else:
        raise AssertionError("make_forward in 32-bit mode did not raise")
    print("DONE")
""")


def test_import_leaves_32_bit_mode_and_float64_setup_says_what_to_do():
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    p = subprocess.run([sys.executable, "-c", CHECK], env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    lines = p.stdout.splitlines()
    assert lines[-1] == "DONE", p.stdout
    errors = [line[len("ERROR "):] for line in lines if line.startswith("ERROR ")]
    assert len(errors) == 3, p.stdout
    f64, f32_contact, forward = errors
    for msg in (f64, forward):
        assert 'run.dtype = "float64"' in msg and "32-bit mode" in msg
        assert "pdjax.enable_x64()" in msg and 'jax.config.update("jax_enable_x64", True)' in msg
        assert 'run.dtype = "float32"' in msg
    assert "terms.contact = true" in f32_contact and "32-bit mode" in f32_contact
    assert "pdjax.enable_x64()" in f32_contact and "terms.contact = false" in f32_contact
