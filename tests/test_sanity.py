"""pdjax.sanity: the warnings a run prints before it starts, each on the scene that earns it and on
none of the built-in ones."""

import numpy as np
import pytest

import pdjax
from pdjax import sanity
from pdjax.scene import apply_overrides, load_raw, scene_from_dict
from pdjax.simulation import node_types
from scenes import SMALL_PLATE

SMALL = SMALL_PLATE


def _warnings(over, scene="plate-impact"):
    sc = pdjax.load_scene(scene, SMALL + over if scene == "plate-impact" else over) if isinstance(scene, str) else scene
    sim = pdjax.setup(sc)
    return sanity.warnings(sc, sim.reference_positions, np.unique(node_types(sc, sim.reference_positions)))


@pytest.mark.parametrize("scene", ["plate-impact", "paper-table1", "lammps-example"])
def test_built_in_scenes_earn_no_warning(scene):
    assert _warnings([], scene) == []


def test_a_fast_indenter_is_told_the_fraction_and_a_time_step_that_fixes_it():
    (w,) = _warnings(["indenter.velocity=[0,-5000,0]"])
    assert "1 x the lattice spacing per step" in w and "run.dt <= 5e-08 s" in w
    # just below the fraction: quiet
    assert _warnings([f"indenter.velocity=[0,{-0.99 * sanity.FAST_FRACTION * 5e-4 / 1e-7},0]"]) == []


def test_an_indenter_that_starts_inside_the_target():
    (w,) = _warnings(["indenter.center=[0,0.0005,0]"])  # R = 1.5 mm, so it reaches 1 mm into the plate
    x0 = pdjax.setup(pdjax.load_scene("plate-impact", SMALL)).reference_positions
    inside = int(np.sum(np.linalg.norm(x0 - [0, 0.0005, 0], axis=1) < 0.0015))
    assert f"{inside} nodes lie within it" in w and "the deepest 1 mm in" in w
    raw = apply_overrides(load_raw("plate-impact"), SMALL)
    raw["indenter"] = {"shape": "plane", "axis": "y", "position": -0.0005, "side": "hi", "stiffness": 1e19,
                       "velocity": [0.0, -300.0, 0.0]}
    (w,) = _warnings([], scene_from_dict(raw))  # a wall 0.5 mm below the top face, pushing down
    layers = int(np.sum(x0[:, 1] > -0.0005 + 1e-12))
    assert f"{layers} nodes lie within it" in w


def test_pair_coefficients_for_an_absent_type():
    over = ["pair=[{types=[1,3],micromodulus=7.8e22,horizon=0.0015001,s00=0.006}]"]
    (w,) = _warnings(over)
    assert "[[pair]] 1 (types [1, 3])" in w and "no node has type 3" in w


def test_warnings_are_printed_by_run_and_silenced_by_the_scene():
    said = []
    over = SMALL + ["indenter.center=[0,0.0005,0]", "run.steps=2"]
    pdjax.run(pdjax.setup(pdjax.load_scene("plate-impact", over)), progress=False, log=said.append)
    assert any(s.startswith("WARNING: the indenter starts inside the target") for s in said)
    said.clear()
    pdjax.run(pdjax.setup(pdjax.load_scene("plate-impact", over + ["output.warnings=false"])), progress=False,
              log=said.append)
    assert not any("starts inside" in s for s in said)
