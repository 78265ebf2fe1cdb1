"""Bad scenes stop with pdjax.SceneError naming the field (and the offending value where there is one)."""

import copy
import dataclasses
import math

import pytest

import pdjax
from pdjax import cli
from pdjax.scene import SceneError, apply_overrides, load_scene, scene_from_dict

A = 5e-4
BASE = {
    "name": "small",
    "material": {"density": 2700.0, "micromodulus": 7.8092e22, "horizon": 3.0001 * A, "s00": 0.00627},
    "lattice": {"spacing": A},
    "target": {"shape": "cylinder", "axis": "y", "center": [0.0, 0.0], "radius": 2e-3, "lo": -1e-3, "hi": 0.0},
    "indenter": {"radius": 1e-3, "stiffness": 1e19, "center": [0.0, 1.05e-3, 0.0], "velocity": [0.0, -100.0, 0.0]},
    "run": {"dt": 5e-8, "steps": 10, "output_every": 5},
}


def _with(**changes):
    """BASE with changes {'section.key': value}; value None deletes the key."""
    raw = copy.deepcopy(BASE)
    for path, value in changes.items():
        *head, last = path.split(".")
        node = raw
        for k in head:
            node = node.setdefault(k, {})
        if value is None:
            node.pop(last)
        else:
            node[last] = value
    return raw


def _error(raw) -> str:
    with pytest.raises(SceneError) as e:
        scene_from_dict(raw)
    return str(e.value)


def test_base_scene_is_valid():
    s = scene_from_dict(BASE)
    assert s.micromodulus == 7.8092e22 and s.node_volume == pytest.approx(A**3)
    assert dataclasses.asdict(s.terms) == {"bonds": True, "breakage": True, "contact": True, "indenter": True}
    assert s.thickness == pytest.approx(1e-3) and s.impact_axis == 1
    assert pdjax.setup(s).n_nodes == 3 * 49


@pytest.mark.parametrize("key", ["colour", "Material"])
def test_unknown_top_level_key(key):
    raw = copy.deepcopy(BASE)
    raw[key] = 1
    assert f"'{key}'" in _error(raw)


@pytest.mark.parametrize("section", ["material", "lattice", "target", "indenter", "run", "terms", "contact",
                                     "metrics", "output", "damage"])
def test_unknown_key_in_section(section):
    msg = _error(_with(**{f"{section}.bogus": 1}))
    assert f"{section}.bogus" in msg


def test_unknown_key_in_clamp():
    raw = copy.deepcopy(BASE)
    raw["clamp"] = [{"shape": "block", "bounds": [0, 1, 0, 1, 0, 1]}, {"shape": "sphere", "center": [0, 0, 0],
                                                                      "radius": 1.0, "thikness": 2}]
    assert "clamp[1].thikness" in _error(raw)


@pytest.mark.parametrize("field,value", [
    ("material.density", -2700.0), ("material.density", 0.0), ("material.micromodulus", -1.0),
    ("material.horizon", 0.0), ("material.s00", -0.1), ("lattice.spacing", 0.0), ("lattice.spacing", -A),
    ("lattice.volume", 0.0), ("target.radius", -1e-3), ("target.radius", 0.0), ("run.dt", 0.0),
    ("run.dt", -1e-8), ("indenter.radius", 0.0), ("indenter.stiffness", -1.0), ("contact.skin", 0.0),
    ("metrics.thickness", -1.0),
])
def test_non_positive_sizes(field, value):
    msg = _error(_with(**{field: value}))
    assert f"'{field}'" in msg and repr(value) in msg and "> 0" in msg


@pytest.mark.parametrize("field,value", [("run.steps", 0), ("run.steps", -5), ("run.steps", 2.5),
                                         ("run.output_every", 0), ("contact.capacity", True)])
def test_counts_must_be_positive_integers(field, value):
    msg = _error(_with(**{field: value}))
    assert f"'{field}'" in msg and "positive integer" in msg


@pytest.mark.parametrize("value", [1.0, 1.5, -0.1])
def test_alpha_range(value):
    msg = _error(_with(**{"material.alpha": value}))
    assert "'material.alpha'" in msg and "0 <= alpha < 1" in msg


def test_non_finite_number():
    msg = _error(_with(**{"material.density": math.inf}))
    assert "'material.density'" in msg and "finite" in msg


def test_horizon_below_spacing():
    msg = _error(_with(**{"material.horizon": 0.9 * A, "terms.contact": False}))
    assert "'material.horizon'" in msg and "lattice.spacing" in msg


def test_contact_needs_a_horizon_of_1_5_spacings():
    msg = _error(_with(**{"material.horizon": 1.2 * A}))
    assert "'material.horizon'" in msg and "terms.contact" in msg
    scene_from_dict(_with(**{"material.horizon": 1.2 * A, "terms.contact": False}))  # fine without contact


def test_empty_target_region():
    # a block between lattice points: no multiple of a inside
    raw = _with(**{"target": {"shape": "block", "bounds": [0.1 * A, 0.9 * A, 0.1 * A, 0.9 * A, 0.0, A]}})
    scene = scene_from_dict(raw)  # the schema is fine; the lattice finds no point
    with pytest.raises(ValueError) as e:
        pdjax.setup(scene)
    assert "target" in str(e.value) and "no lattice point" in str(e.value)


def test_cli_empty_target_exits_2(tmp_path, capsys):
    path = tmp_path / "empty.toml"
    raw = _with(**{"target": {"shape": "block", "bounds": [0.1 * A, 0.9 * A, 0.1 * A, 0.9 * A, 0.0, A]}})
    path.write_text(scene_from_dict(raw).to_toml())
    assert cli.main(["run", str(path), "-o", str(tmp_path / "x.h5"), "--no-progress"]) == 2
    assert "target" in capsys.readouterr().err


def test_every_node_clamped():
    raw = _with(**{"clamp": [{"shape": "sphere", "center": [0.0, 0.0, 0.0], "radius": 1.0}]})
    with pytest.raises(ValueError, match="clamp"):
        pdjax.setup(scene_from_dict(raw))


@pytest.mark.parametrize("value", ["float16", "double", 64])
def test_dtype(value):
    msg = _error(_with(**{"run.dtype": value}))
    assert "'run.dtype'" in msg and "float64" in msg and "float32" in msg


@pytest.mark.parametrize("field,value,words", [
    ("material.density", "2700", "number"), ("material.s00", True, "number"), ("run.dt", [1e-8], "number"),
    ("indenter.center", [0.0, 1.0], "3 numbers"), ("indenter.velocity", [0.0, -100.0, 0.0, 1.0], "3 numbers"),
    ("indenter.center", "origin", "list"), ("target.bounds", [0, 1, 0, 1], "6 numbers"),
    ("terms.contact", "yes", "true or false"), ("terms.breakage", 1, "true or false"),
    ("output.path", 5, "string"), ("name", 3, "string"), ("target.shape", "cube", "block"),
    ("target.axis", "w", "x, y, z"), ("metrics.axis", 1, "x, y, z"),
])
def test_wrong_types(field, value, words):
    raw = _with(**{field: value})
    if field == "target.bounds":
        raw["target"] = {"shape": "block", "bounds": value}
    msg = _error(raw)
    assert f"'{field}'" in msg and words in msg


def test_target_not_a_table():
    raw = _with(target=5)
    assert "'target'" in _error(raw)


@pytest.mark.parametrize("field", ["material.density", "material.horizon", "material.s00", "lattice.spacing",
                                   "run.dt", "run.steps", "indenter.radius", "indenter.stiffness",
                                   "indenter.center", "indenter.velocity", "target.shape"])
def test_missing_required_field(field):
    msg = _error(_with(**{field: None}))
    assert f"'{field}'" in msg and "missing" in msg


@pytest.mark.parametrize("key", ["radius", "lo", "hi", "center"])
def test_cylinder_missing_its_geometry(key):
    msg = _error(_with(**{f"target.{key}": None}))
    assert f"'target.{key}'" in msg and "cylinder" in msg


@pytest.mark.parametrize("section", ["material", "lattice", "target", "run"])
def test_missing_required_section(section):
    raw = copy.deepcopy(BASE)
    del raw[section]
    assert f"[{section}]" in _error(raw)


def test_both_or_neither_modulus():
    both = _error(_with(**{"material.bulk_modulus": 69e9}))
    neither = _error(_with(**{"material.micromodulus": None}))
    for msg in (both, neither):
        assert "material.micromodulus" in msg and "material.bulk_modulus" in msg


def test_bulk_modulus_gives_micromodulus():
    s = scene_from_dict(_with(**{"material.micromodulus": None, "material.bulk_modulus": 69e9}))
    assert s.micromodulus == pytest.approx(18 * 69e9 / (math.pi * (3.0001 * A) ** 4), rel=1e-14)


def test_indenter_switched_on_without_table():
    raw = _with(**{"indenter": None, "terms.indenter": True})
    assert "'terms.indenter'" in _error(raw)
    # left at its default, a scene without [indenter] simply has no indenter
    assert scene_from_dict(_with(indenter=None)).terms.indenter is False


def test_region_bounds_order_and_target_side():
    raw = _with(target={"shape": "block", "bounds": [0.0, 1e-3, 2e-3, 1e-3, 0.0, 1e-3]})
    assert "'target.bounds'" in _error(raw) and "yhi" in _error(raw)
    assert "'target.hi'" in _error(_with(**{"target.lo": 1e-3, "target.hi": 0.0}))
    assert "'target.side'" in _error(_with(**{"target.side": "out"}))


def test_invalid_toml_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[material]\ndensity = = 3\n")
    with pytest.raises(SceneError) as e:
        load_scene(p)
    assert "bad.toml" in str(e.value) and "not valid TOML" in str(e.value)


def test_nonexistent_file(tmp_path):
    with pytest.raises(SceneError) as e:
        load_scene(tmp_path / "nope.toml")
    assert "nope.toml" in str(e.value) and "does not exist" in str(e.value)


def test_unknown_builtin_scene():
    with pytest.raises(SceneError) as e:
        load_scene("plate-impakt")
    msg = str(e.value)
    assert "plate-impakt" in msg and all(n in msg for n in ("plate-impact", "paper-table1", "lammps-example"))


def test_bad_override():
    with pytest.raises(SceneError, match="material.density"):
        load_scene("plate-impact", ["material.density=-1"])
    with pytest.raises(SceneError, match="key=value"):
        load_scene("plate-impact", ["material.density"])
    with pytest.raises(SceneError, match="clamp.3.radius"):
        load_scene("plate-impact", ["clamp.3.radius=1.0"])
    with pytest.raises(SceneError, match="'material.alpha'"):
        load_scene("plate-impact", {"material.alpha": 2.0})


def test_overrides_apply():
    s = load_scene("plate-impact", ["material.alpha=0.25", "indenter.velocity=[0,-200,0]", "clamp.0.radius=0.008",
                                    "run.dtype=float32"])
    assert s.material.alpha == 0.25 and s.indenter.velocity == (0.0, -200.0, 0.0)
    assert s.clamps[0].radius == 0.008 and s.run.dtype == "float32"
    raw = apply_overrides(BASE, {"run.steps": 3})
    assert raw["run"]["steps"] == 3 and BASE["run"]["steps"] == 10  # a copy
    t = s.with_overrides(["material.s00=0.005"])
    assert t.material.s00 == 0.005 and t.material.alpha == 0.25 and s.material.s00 == 0.00627
    with pytest.raises(SceneError, match="material.s00"):
        s.with_overrides({"material.s00": -1.0})


@pytest.mark.parametrize("field,value,allowed", [
    ("damage.width", 0.0, "0 < width < 1"), ("damage.width", 1.0, "0 < width < 1"), ("damage.width", -0.1, "0 < width < 1"),
    ("damage.model", "soft", "sharp, smooth"), ("metrics.damage_temperature", -0.01, ">= 0"),
    ("metrics.length_temperature", -1e-5, ">= 0"),
])
def test_smooth_damage_fields(field, value, allowed):
    msg = _error(_with(**{field: value}))
    assert field in msg and repr(value) in msg and allowed in msg


def test_smooth_damage_scene_is_valid():
    s = scene_from_dict(_with(**{"damage.model": "smooth", "damage.width": 0.03}))
    assert dataclasses.asdict(s.damage) == {"model": "smooth", "width": 0.03}
    assert dataclasses.asdict(scene_from_dict(BASE).damage) == {"model": "sharp", "width": 0.1}
