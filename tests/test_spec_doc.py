"""docs/calibration-file.md is the calibration file's tables (`inverse.spec.FIELDS`) rendered by
`inverse.spec.schema_markdown`: regenerate it when a field changes (the command is in its header).
The tables are also what `load_spec` accepts, and their defaults what it and `pdjax calibrate` take."""

import dataclasses
import inspect
import tomllib
from pathlib import Path

import pytest

from inverse import spec as S
from inverse.calibrate import calibrate
from inverse.optimizers import levenberg_marquardt
from inverse.targets import METRICS, SIGMA_FIELD, Target
from inverse.uncertainty import UNCERTAINTIES
from pdjax.forward import PARAMETERS

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "calibration-file.md"


def test_docs_calibration_file_md_is_the_generated_reference():
    assert DOC.read_text() == S.schema_markdown(), f"docs/calibration-file.md is out of date: run {S.SCHEMA_DOC_COMMAND}"


def test_every_table_and_field_is_rendered():
    md = S.schema_markdown()
    assert S.SCHEMA_DOC_COMMAND in md.splitlines()[2]
    assert list(S.FIELDS) == ["", "parameters", "optimizer", "output", "truth", "target"]
    for name, fields in S.FIELDS.items():
        if name:
            assert f"\n## {f'[[{name}]]' if name in S.SECTIONS_LIST else f'[{name}]'}\n" in md, name
        for key in fields:
            assert f"| `{key}` |" in md, (name, key)
    assert ('| `impact_points` | integer 1 to 64 or `"scene"` | `4` with a sphere indenter, else `"scene"` | '
            "the model's radius: the mean over this many sphere centres") in md
    assert "| `max_iter` | integer >= 0 | `20` | the most updates; pdjax calibrate --max-iter overrides it |" in md
    assert '| `method` | one of `"levenberg-marquardt"`, `"adam"`, `"sgd"` | `"levenberg-marquardt"` |' in md
    assert "| `init` | number | **required** |" in md
    assert "| `history` | string (a path) | `<file stem>-history.json` |" in md
    assert "| `jacobian_every` | integer >= 0 | `0` (`1` with residuals = \"smooth\") |" in md
    assert ", ".join(PARAMETERS) in md  # the names [parameters] allows


def test_the_tables_are_what_load_spec_accepts():
    """A key load_spec accepts is a row of the tables, and only those: the allowed sets are the tables'
    keys, and the tables cover every field of a Target, every metric, sigma and parameter."""
    assert S.TOP == set(S.TOP_TABLE) | {"parameters", "optimizer", "output", "truth", "target"}
    assert set(S.TOP_TABLE) == {"scene", "set", "steps", "residual_steps", "gradient", "jacobian", "residuals",
                                "impact_points", "survey"}
    assert S.OPTIMIZER_FIELDS == set(S.OPTIMIZER_TABLE) == {
        "method", "learning_rate", "damping", "max_step", "max_iter", "tol", "loss_tol", "jacobian_every",
        "roughness", "min_step", "rank", "uncertainty"}
    assert S.PARAMETER_FIELDS == set(S.PARAMETER_TABLE) == {"init", "lower", "upper"}
    assert S.OUTPUT_FIELDS == set(S.OUTPUT_TABLE) == {"history", "plot"}
    assert S.TARGET_FIELDS == set(METRICS) | set(SIGMA_FIELD.values()) | {"label", "history_steps"}
    assert S.TARGET_FIELDS == {f.name for f in dataclasses.fields(Target)} - {"overrides"}
    assert set(S.TARGET_TABLE) == S.TARGET_FIELDS | set(PARAMETERS)
    assert set(S.PARAMETER_TEXT) == set(PARAMETERS)


def test_the_tables_defaults_are_the_ones_taken(tmp_path):
    """Defaults in the tables against what a minimal file loads to and what calibrate and the
    optimisers take when a file leaves a field out."""
    p = tmp_path / "minimal.toml"
    p.write_text(S.EXAMPLE)
    spec = S.load_spec(p)
    assert (spec.gradient, spec.jacobian, spec.residuals, spec.residual_steps, spec.steps) == \
        ("frozen", "forward", "sharp", "end", None)
    assert spec.impact_points == S.DEFAULT_IMPACT_POINTS  # plate-impact has a sphere
    o = spec.optimizer
    for k in ("method", "max_iter", "rank", "uncertainty"):
        assert o[k] == S.OPTIMIZER_TABLE[k].default, k
    assert {k: o[k] for k in S.SHARP_DEFAULTS} == S.SHARP_DEFAULTS
    assert (spec.history.name, spec.plot.name) == ("minimal-history.json", "minimal.png")
    cal = inspect.signature(calibrate).parameters
    assert (cal["tol"].default, cal["loss_tol"].default) == (S.OPTIMIZER_TABLE["tol"].default,
                                                           S.OPTIMIZER_TABLE["loss_tol"].default)
    lm = inspect.signature(levenberg_marquardt).parameters
    for k in ("damping", "max_step"):
        assert lm[k].default == S.OPTIMIZER_TABLE[k].default, k
    assert S.OPTIMIZER_TABLE["uncertainty"].type == S._one_of(UNCERTAINTIES)
    assert "s00: `0.0`, alpha: `0.0`, others: `-inf`" == S.PARAMETER_TABLE["lower"].default
    assert "s00: `inf`, alpha: `1.0`, others: `inf`" == S.PARAMETER_TABLE["upper"].default
    assert (spec.init, spec.bounds, spec.truth) == ({"s00": 0.004389, "alpha": 0.325}, {},
                                                    {"s00": 0.00627, "alpha": 0.25})


def test_the_example_is_examples_twin_toml():
    assert tomllib.loads(S.EXAMPLE) == tomllib.loads((ROOT / "examples" / "twin.toml").read_text())
    assert "```toml\n" + S.EXAMPLE + "```\n" in S.schema_markdown()


@pytest.mark.parametrize("section, text", [("", "unknown field 'sceen'"), ("optimizer", "optimizer.maxiter: unknown"),
                                           ("output", "output.png: unknown")])
def test_a_key_outside_the_tables_is_refused(tmp_path, section, text):
    key = {"": "sceen", "optimizer": "maxiter", "output": "png"}[section]
    body = S.EXAMPLE.replace("[truth]", f"[{section}]\n{key} = 1\n\n[truth]") if section else f"{key} = 1\n" + S.EXAMPLE
    p = tmp_path / "bad.toml"
    p.write_text(body)
    with pytest.raises(S.SpecError, match=text):
        S.load_spec(p)


@pytest.mark.parametrize("path", sorted((ROOT / "examples").glob("*.toml")), ids=lambda p: p.name)
def test_every_example_calibration_file_loads(path):
    """Each file in examples/ is a valid calibration file: its targets, parameters and truth load."""
    spec = S.load_spec(path)
    assert spec.targets and spec.init
    assert set(spec.truth) <= set(spec.init)
