"""`pdjax.validation.lammps_plate.plate_script`: the LAMMPS input of plate-impact, read back by `pdjax.lammps`
into the scene pdjax runs (no LAMMPS needed)."""

import pdjax
from pdjax.lammps import parse_lammps_text, scene_from_deck
from pdjax.validation.lammps_plate import plate_script


def _read(text: str, steps: int = 400):
    return scene_from_deck(parse_lammps_text(text + f"run {steps}\n"))


def test_default_script_is_the_plate_impact_scene():
    lmp = _read(plate_script(300.0, 0.0))
    ours = pdjax.load_scene("plate-impact")
    assert lmp.material.s00 == ours.material.s00 and lmp.material.alpha == ours.material.alpha
    for field in ("density", "micromodulus", "horizon"):
        assert getattr(lmp.material, field) == getattr(ours.material, field), field
    assert lmp.lattice.spacing == ours.lattice.spacing and lmp.run.dt == ours.run.dt
    assert (lmp.target.shape, lmp.target.radius, lmp.target.lo, lmp.target.hi) == \
        (ours.target.shape, ours.target.radius, ours.target.lo, ours.target.hi)
    (clamp,), (own,) = lmp.clamps, ours.clamps
    assert (clamp.side, clamp.radius) == (own.side, own.radius)
    for field in ("shape", "stiffness", "radius", "center", "velocity"):
        assert getattr(lmp.indenter, field) == getattr(ours.indenter, field), field


def test_arguments_reach_the_script():
    text = plate_script("250", 0.2, s00=0.0058, radius=0.006, clamp=0.005, cx=1.25e-4, cz=-0.5e-4)
    assert "variable vy equal -250\n" in text and "run" not in text  # a string as written; no run command
    lmp = _read(text)
    assert (lmp.material.s00, lmp.material.alpha) == (0.0058, 0.2)
    assert lmp.target.radius == 0.006 and lmp.clamps[0].radius == 0.005
    assert lmp.indenter.center == (1.25e-4, 0.00155, -0.5e-4) and lmp.indenter.velocity == (0.0, -250.0, 0.0)
