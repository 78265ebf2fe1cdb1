"""A calibration described in a TOML file (``pdjax calibrate TARGETS.toml``, `load_spec`).

Every field, its type, default and meaning is in docs/calibration-file.md, generated from `FIELDS`
below (``python -m inverse.spec > docs/calibration-file.md``).  A short file:

    scene = "plate-impact"                 # built-in scene or a scene TOML file (relative to this file)

    [parameters]                           # what is calibrated, its start and optional bounds
    s00 = { init = 0.004389 }
    alpha = { init = 0.325, lower = 0.0, upper = 1.0 }

    [[target]]                             # one per experiment
    speed = 200.0                          # parameters of this experiment (pdjax.forward.PARAMETERS)
    perforation_radius = 2.99131e-3        # metres

Lengths are metres, as everywhere in pdjax.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import optax

from inverse.optimizers import levenberg_marquardt
from inverse.targets import ENERGIES, LENGTHS, METRICS, PRIOR_METRICS, SERIES, SIGMA_FIELD, Target, last_history_step
from inverse.transforms import DEFAULT_BOUNDS
from inverse.uncertainty import UNCERTAINTIES
from pdjax.forward import PARAMETERS
from pdjax.scene import REQUIRED, Scene, SceneError, builtin_scenes, load_scene

RANKS = ("auto", "trend", "loss")
METHODS = ("levenberg-marquardt", "adam", "sgd")
GRADIENTS = ("frozen", "full")
JACOBIANS = ("forward", "reverse")
RESIDUALS = ("sharp", "smooth")
DEFAULT_IMPACT_POINTS = 4  # precision per CPU-second: studies/impact-point-ensemble/ensemble_floor.py
MAX_IMPACT_POINTS = 64
# The global stage runs its points in one batched call (each a run of every target): a typo such as
# 10**9 would only find out from the memory it cannot allocate.  The default is 24 (inverse.survey).
MAX_SURVEY = 1024
# The values a parameter can take at all, as pdjax.scene checks the same fields: (lowest, highest,
# lowest allowed itself); the highest never is.  Bounds may touch these ends: the fit stays strictly
# between its bounds (inverse.transforms).  Parameters not named here take any finite value.
PHYSICAL = {"micromodulus": (0.0, math.inf, False), "density": (0.0, math.inf, False), "s00": (0.0, math.inf, False),
            "alpha": (0.0, 1.0, True), "dt": (0.0, math.inf, False), "indenter_stiffness": (0.0, math.inf, False),
            "indenter_radius": (0.0, math.inf, False), "damage_width": (0.0, 1.0, False),
            "speed": (0.0, math.inf, False)}
# optimiser defaults per residual model (the optimizer table overrides each)
SHARP_DEFAULTS = {"jacobian_every": 0, "roughness": 0.1, "min_step": 0.1}
SMOOTH_DEFAULTS = {"jacobian_every": 1, "roughness": 0.02, "min_step": 0.0}


# --- every field of a calibration file: section -> field -> Field ------------------------------------
class Field(NamedTuple):
    """One field: ``type``, the values allowed (Markdown); ``default``, what a file that leaves it out
    gets (a value, `pdjax.scene.REQUIRED`, None for nothing, or a `Derived` text); ``text``, its meaning."""

    type: str
    default: Any
    text: str


class Derived(str):
    """A default that depends on other fields or on the file, as it reads in docs/calibration-file.md."""


def _one_of(options) -> str:
    return "one of " + ", ".join(f'`"{o}"`' for o in options)


def _by_residuals(key: str) -> Derived:
    return Derived(f"`{SHARP_DEFAULTS[key]!r}` (`{SMOOTH_DEFAULTS[key]!r}` with residuals = \"smooth\")")


def _range_text(name: str) -> str:
    """The values parameter ``name`` may take (`PHYSICAL`), as the type column reads."""
    if name not in PHYSICAL:
        return "finite number"
    lo, hi, closed = PHYSICAL[name]
    if hi == math.inf:
        return f"number {'>=' if closed else '>'} {lo:g}"
    return f"number, {lo:g} {'<=' if closed else '<'} x < {hi:g}"


def _bound_default(side: int) -> Derived:
    rest = (-math.inf, math.inf)[side]
    return Derived(", ".join(f"{n}: `{b[side]!r}`" for n, b in DEFAULT_BOUNDS.items()) + f", others: `{rest!r}`")


TOP_TABLE = {
    "scene": Field("string", "plate-impact", "the scene fitted: a built-in scene (listed by pdjax scenes) or a scene "
                   "TOML file, relative to this file"),
    "set": Field("list of strings", [], "scene overrides 'key=value', as with pdjax run --set; those of pdjax "
                 "calibrate --set come after them"),
    "steps": Field("integer, 1 to the scene's run.max_steps", Derived("`inverse.spec.default_steps`"), "horizon of "
                   "the smooth model (its Jacobian; with residuals = \"smooth\" its residuals too); default the "
                   "scene's run.steps, or, when the targets vary a sphere's speed, hole_steps at the slowest of them; "
                   "at least the last of any history_steps; the default too must not exceed run.max_steps"),
    "residual_steps": Field('`"end"`, `"settled"` or an integer, 1 to the scene\'s run.max_steps', "end",
                            "horizon of the sharp model (the residuals): end: the scene's run.steps, the state a "
                            "measured hole is in; settled: until the radius holds for 100 steps, capped there "
                            "(docs/calibration.md before using it); a number: that many steps; only with residuals = "
                            "\"sharp\""),
    "gradient": Field(_one_of(GRADIENTS), "frozen", "the smooth model's derivative: frozen (breaking at a frozen "
                      "stretch, bounded over long runs) or full (exact; docs/differentiable.md)"),
    "jacobian": Field(_one_of(JACOBIANS), "forward", "how the Jacobian is computed: forward (jax.jacfwd) or reverse "
                      "(jax.jacrev)"),
    "residuals": Field(_one_of(RESIDUALS), "sharp", "the model fitted: sharp (LAMMPS semantics) or smooth; the "
                       "Jacobian always comes from the smooth model"),
    "impact_points": Field(f'integer 1 to {MAX_IMPACT_POINTS} or `"scene"`',
                           Derived(f'`{DEFAULT_IMPACT_POINTS}` with a sphere indenter, else `"scene"`'),
                           "the model's radius: the mean over this many sphere centres at sub-lattice offsets "
                           "(pdjax.impact_points; needs a sphere indenter), or scene: the scene's own centre only (to "
                           "match radii of runs centred on a lattice column)"),
    "survey": Field(f'`"auto"` or an integer 0 to {MAX_SURVEY}', "auto", "the global stage (inverse.survey): the "
                    "residual model at the start and this many Halton points over a box around it (alpha 0-0.5, a "
                    "scale parameter a factor 2 either way), in one batched call, each target at its first impact "
                    "point; then a local fit from the best point of each basin whose loss comes near the best (at most "
                    "3), and the result names every basin that fits within the noise; 0: one local fit from the start; "
                    "auto: one local fit from the start, then the global stage of 24 points only if that fit's loss is "
                    "above the 95 % range of chi^2 (a false basin), the first fit one of its basins; other than 0, at "
                    "most 8 calibrated parameters (the Halton bases)"),
}
PARAMETER_TABLE = {
    "init": Field("number", REQUIRED, "starting value, strictly inside the bounds; NAME = X is short for "
                  "NAME = { init = X }"),
    "lower": Field("number, within the parameter's range", _bound_default(0), "lower bound (inverse.transforms."
                   "DEFAULT_BOUNDS when neither bound is given, or the other one is); an upper bound needs a finite "
                   "lower one; both lie within the values the parameter can take (its type as a [[target]] field: "
                   "s00 >= 0, 0 <= alpha <= 1, ...), which the fit, strictly between them, then never leaves"),
    "upper": Field("number > lower, within the parameter's range", _bound_default(1), "upper bound (inverse."
                   "transforms.DEFAULT_BOUNDS when neither bound is given, or the other one is)"),
}
OPTIMIZER_TABLE = {
    "method": Field(_one_of(METHODS), "levenberg-marquardt", "the optimiser: damped Gauss-Newton steps "
                    "(inverse.optimizers.levenberg_marquardt), or optax's adam or sgd with learning_rate"),
    "learning_rate": Field("finite number > 0", 0.05, "adam, sgd: the step size (optimiser coordinates)"),
    "damping": Field("finite number >= 0", 1e-3, "levenberg-marquardt: the damping lambda at the start"),
    "max_step": Field("finite number > 0", 0.5, "levenberg-marquardt: the trust radius at the start and its ceiling, "
                      "in the optimiser's coordinates (for log s00, 1.0 is a factor e)"),
    "max_iter": Field("integer >= 0", 20, "the most updates; pdjax calibrate --max-iter overrides it"),
    "tol": Field("finite number >= 0", 1e-3, "stop when an improving step changes every parameter by less than this, "
                 "relative to its value (where a trend ranks the points: only once the trend fits within the "
                 "sigmas' 95 % range, or after 3 such steps in a row, a stalled walk)"),
    "loss_tol": Field("finite number >= 0", 0.0, "stop when the loss drops below this"),
    "jacobian_every": Field("integer >= 0", _by_residuals("jacobian_every"), "differentiate every k-th iteration (0: "
                            "only at the start); in between, the steps follow a trend fitted over the points seen"),
    "roughness": Field("finite number >= 0", _by_residuals("roughness"), "scale (optimiser coordinates) below which "
                       "the objective is rough: the trend is fitted over points about 3 x roughness apart (0: no "
                       "trend)"),
    "min_step": Field("finite number >= 0", _by_residuals("min_step"), "levenberg-marquardt: the floor of the trust "
                      "radius, at most max_step (its default is set for levenberg-marquardt only)"),
    "rank": Field(_one_of(RANKS), "auto", "which point is best: trend (the lowest loss of the fitted trend) or loss "
                  "(the lowest loss computed); auto: trend with an impact-point ensemble and a trend fitted (unless "
                  "jacobian_every = 1 or roughness = 0), else loss"),
    "uncertainty": Field(_one_of(UNCERTAINTIES), "auto", "the reported covariance: linear (Gauss-Newton); probe: "
                         "that, checked against the loss along its long axis (2 or more extra runs); map: widened to "
                         "the posterior of the loss mapped in rings of 8 points around the estimate (8 to 32 extra "
                         "runs of every impact point, one batched call a ring); auto: map where a trend is fitted (a "
                         "rough loss: sharp residuals, unless jacobian_every = 1 or roughness = 0), else linear; a "
                         "fit outside the chi^2 test's 95 % range reads its map in units of chi^2 / (m - n), and a "
                         "basin the global stage does not report is not mapped"),
}
OUTPUT_TABLE = {
    "history": Field("string (a path)", Derived("`<file stem>-history.json`"), "the fit's history (JSON: a name "
                     "ending in .json); pdjax calibrate --history overrides it; not a file the calibration reads"),
    "plot": Field("string (a path)", Derived("`<file stem>.png`"), "loss and parameters against iteration (an image: a "
                  "name ending in .png, .pdf, .svg or .jpg); pdjax calibrate --plot overrides it; not a file the "
                  "calibration reads"),
}
TRUTH_TABLE = {
    "NAME": Field("number, within the parameter's range", None, "the known value of calibrated parameter NAME (twin "
                  "experiments): the summary gives the fit's error and the plot draws it"),
}
PARAMETER_TEXT = {  # what each parameter of pdjax.forward.PARAMETERS is, as a [[target]] field
    "micromodulus": "PMB micromodulus c (N/m^6)",
    "density": "mass density rho (kg/m^3)",
    "s00": "critical stretch parameter s00",
    "alpha": "critical stretch parameter alpha",
    "dt": "time step (s)",
    "indenter_stiffness": "indenter stiffness K (N/m^5)",
    "indenter_radius": "sphere radius R (m)",
    "indenter_center": "indenter centre at t = 0 (m): one number, given to all three coordinates",
    "indenter_velocity": "indenter velocity (m/s): one number, given to all three components; or give speed",
    "damage_width": "width w of the smooth model's breaking band (units of s00)",
    "speed": "indenter speed (m/s) along the scene's direction of motion",
}


def _metric_field(name: str) -> Field:
    if name in SERIES:
        return Field("list of numbers", None, "the indenter's work so far (J) at each of history_steps: one "
                     "residual per window between them (the first from step 0)")
    unit = " (m)" if name in LENGTHS else " (J)" if name in ENERGIES else ""  # else a fraction, 0 to 1
    kind = "number >= 0" if unit else "number, 0 <= x <= 1"
    text = {"perforation_radius": "measured perforation radius", "back_face_deflection": "measured back-face "
            "deflection", "ejected_fraction": "fraction of the plate's nodes (or mass) moved out of its thickness",
            "mean_damage": "mean damage of the plate (pdjax.metrics)", "absorbed_energy": "the indenter's work on the "
            "plate; for a projectile, the kinetic energy it lost", "peak_deflection": "measured peak back-face "
            "deflection over the run (the retained plate's largest, followed at every step)",
            "permanent_deflection": "measured permanent back-face deflection (the retained plate's mean "
            "deflection over the run's last half)"}.get(name, name.replace("_", " "))
    return Field(kind, None, text + unit)


_SIGMA_DEFAULT = {  # inverse.targets.sigmas; with an impact-point ensemble at least its standard error
    "radius_sigma": "one lattice column: a^2 / (2 pi r)", "deflection_sigma": "5 % of the value",
    "peak_sigma": "5 % of the value", "permanent_sigma": "5 % of the value",
    "ejected_sigma": "one node in N", "damage_sigma": "one node in N",
    "energy_sigma": "5 % of the value (needs a value > 0)",
    "history_sigma": "0.1 % of the series' largest value"}


def _sigma_field(metric: str, name: str) -> Field:
    unit = "m" if metric in LENGTHS else "J" if metric in ENERGIES + SERIES else "a fraction"
    kind = "number > 0, or a list of them, one per window" if metric in SERIES else "number > 0"
    return Field(kind, Derived(_SIGMA_DEFAULT.get(name, "(none)")), f"standard uncertainty of {metric} ({unit})")


TARGET_TABLE = {
    **{k: f for metric in METRICS for k, f in ((metric, _metric_field(metric)),
                                               (SIGMA_FIELD[metric], _sigma_field(metric, SIGMA_FIELD[metric])))},
    "history_steps": Field("list of increasing integers > 0", None, "the time steps (of the scene's dt) of "
                           "absorbed_energy_history, one per value; needs absorbed_energy_history"),
    "label": Field("string", "", "the target's name in the output (default its parameters)"),
    **{name: Field(_range_text(name), None, f"this experiment's {PARAMETER_TEXT.get(name, name)}; not a calibrated "
                   "parameter") for name in PARAMETERS},
}
FIELDS: dict[str, dict[str, Field]] = {"": TOP_TABLE, "parameters": PARAMETER_TABLE, "optimizer": OPTIMIZER_TABLE,
                                       "output": OUTPUT_TABLE, "truth": TRUTH_TABLE, "target": TARGET_TABLE}
SECTIONS_LIST = {"target"}  # [[target]]: a list of tables
SECTION_NOTES = {
    "parameters": "What is calibrated (required, at least one): `NAME = { init = 0.0044, lower = 0.0 }`, or "
                  "`NAME = 0.0044` for init alone. NAME is one of pdjax.forward.PARAMETERS: "
                  + ", ".join(PARAMETERS) + ". A parameter is either calibrated or set per target, not both. The "
                  "fields of each:",
    "optimizer": "Optional. The defaults of jacobian_every, roughness and min_step depend on residuals "
                 "(inverse.spec.SHARP_DEFAULTS, SMOOTH_DEFAULTS; docs/calibration.md, \"Defaults\"). damping, "
                 "max_step and min_step act with levenberg-marquardt only, learning_rate with adam and sgd only.",
    "output": "Optional: where pdjax calibrate writes (paths relative to the working directory).",
    "truth": "Optional: `NAME = value` for any calibrated parameter, the known values (twin experiments).",
    "target": "One table per experiment (required, at least one): the parameters that differ between experiments "
              "(any of pdjax.forward.PARAMETERS; the rest are the scene's or the calibrated values) and at least one "
              "measured metric: " + ", ".join(METRICS) + ". Residuals are (predicted - measured) / sigma; an "
              "omitted sigma has the default below, and with an impact-point ensemble at least the ensemble's "
              "standard error (inverse.targets.sigmas).",
}
# the fields load_spec accepts, from the tables above
TOP = set(TOP_TABLE) | (set(FIELDS) - {""})  # the tables are top-level fields too
PARAMETER_FIELDS = set(PARAMETER_TABLE)
OPTIMIZER_FIELDS = set(OPTIMIZER_TABLE)
OUTPUT_FIELDS = set(OUTPUT_TABLE)
TARGET_FIELDS = set(TARGET_TABLE) - set(PARAMETERS)


class SpecError(ValueError):
    """A calibration file is malformed: the message names the field, the value and what is allowed."""


@dataclass
class Spec:
    path: Path
    scene: Scene
    steps: int | None
    gradient: str
    jacobian: str
    residuals: str
    init: dict[str, float]
    bounds: dict[str, tuple]
    targets: list[Target]
    optimizer: dict[str, Any]
    history: Path
    plot: Path
    truth: dict[str, float] = field(default_factory=dict)
    residual_steps: int | str = "end"
    impact_points: int | str = "scene"
    survey: int | str = "auto"
    inputs: tuple[Path, ...] = ()  # the files the calibration reads (the file itself, its scene file): never outputs

    def make_optimizer(self) -> optax.GradientTransformation:
        o, d = self.optimizer, OPTIMIZER_TABLE
        if o["method"] == "levenberg-marquardt":
            return levenberg_marquardt(damping=o.get("damping", d["damping"].default),
                                       max_step=o.get("max_step", d["max_step"].default),
                                       min_step=o.get("min_step", 0.0))
        lr = o.get("learning_rate", d["learning_rate"].default)
        return optax.adam(lr) if o["method"] == "adam" else optax.sgd(lr)


def _num(where: str, v, positive: bool = False, finite: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(float(v)):
        raise SpecError(f"{where} = {v!r}: must be a number")
    if finite and not math.isfinite(v):
        raise SpecError(f"{where} = {v!r}: must be a finite number" + (" > 0" if positive else ""))
    if positive and not v > 0:
        raise SpecError(f"{where} = {v!r}: must be > 0")
    return float(v)


def _physical(where: str, name: str, v) -> float:
    """``v`` as a value of parameter ``name``: finite and within `PHYSICAL`."""
    x = _num(where, v, finite=True)
    if name in PHYSICAL:
        lo, hi, closed = PHYSICAL[name]
        if not ((lo <= x if closed else lo < x) and x < hi):
            raise SpecError(f"{where} = {v!r}: {name} must be a {_range_text(name)}")
    return x


def _check_bounds(where: str, name: str, lo: float, hi: float) -> None:
    """Bounds within the parameter's range (the fit stays strictly between them, so they may touch its
    ends), finite below where finite above (inverse.transforms)."""
    plo, phi, _ = PHYSICAL.get(name, (-math.inf, math.inf, False))
    allowed = f"{name} is a {_range_text(name)}, so its bounds lie in [{plo:g}, {phi:g}]"
    if lo == -math.inf and hi < math.inf:
        raise SpecError(f"{where}: upper = {hi!r} with no lower bound: an upper bound needs a finite lower one (the "
                        f"fit maps the interval between them; {allowed})")
    for side, b in (("lower", lo), ("upper", hi)):  # lower = upper = an end: lower < upper below refuses it
        if not plo <= b <= phi:
            raise SpecError(f"{where}.{side} = {b!r}: outside the values {name} can take ({allowed})")
    if not lo < hi:
        raise SpecError(f"{where}: lower = {lo!r}, upper = {hi!r}: need lower < upper")


def _table(where: str, name: str, v, example: str) -> dict:
    """``v`` must be a TOML table (``[name]``): a clear error instead of a traceback further on."""
    if not isinstance(v, dict):
        raise SpecError(f"{where}: {name} = {v!r}: must be a table, e.g. {example}")
    return v


def _positive_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v > 0


def load_spec(path: str | Path, overrides: list[str] | None = None) -> Spec:
    """Read and check a calibration file (its fields: `FIELDS`, docs/calibration-file.md); ``overrides``
    are extra scene overrides (``--set``)."""
    path = Path(path)
    raw = _read(path)
    where = path.name
    unknown = sorted(set(raw) - TOP)
    if unknown:
        raise SpecError(f"{where}: unknown field '{unknown[0]}'; allowed: {', '.join(sorted(TOP))}")
    scene, scene_file = _scene(raw, path, overrides)
    top = _model_options(raw, where, scene)
    init, bounds = _parameters(raw, where)
    _check_survey(where, top["survey"], init)
    opt = _optimizer(raw, where, top["residuals"])
    targets = _targets(raw, where, init)
    _check_horizons(where, targets, scene, top)
    _check_steered(where, targets, top["residuals"])
    history, plot = _output(raw, path)
    truth = _truth(raw, where, init)
    inputs = (path,) + ((scene_file,) if scene_file is not None else ())
    return Spec(path=path, scene=scene, init=init, bounds=bounds, targets=targets, optimizer=opt, history=history,
                plot=plot, truth=truth, inputs=inputs, **top)


def _check_steered(where: str, targets: list[Target], residuals: str) -> None:
    """With sharp residuals the walk is steered by the smooth slopes of PRIOR_METRICS only (the others'
    are too far from the sharp model's: studies/second-observable): a file measuring none of them has no slope."""
    if residuals == "sharp" and not any(getattr(t, m) is not None for t in targets for m in PRIOR_METRICS):
        raise SpecError(f"{where}: no target gives {' or '.join(PRIOR_METRICS)}: with residuals = 'sharp' the walk "
                        "is steered by the smooth model's slope of that metric alone (the other metrics' smooth "
                        "slopes are too far from the sharp model's to steer it); add a target with "
                        f"{PRIOR_METRICS[0]}, or set residuals = 'smooth' to fit the smooth model")


def _truth(raw: dict, where: str, init: dict[str, float]) -> dict[str, float]:
    """[truth]: known values of the calibrated parameters (twin experiments); the summary and the plot
    compare each with its fitted value, so a truth of a parameter not fitted would be dropped unseen."""
    table = _table(where, "truth", raw.get("truth", {}), "[truth] with s00 = 0.00627")
    bad = sorted(set(table) - set(PARAMETERS))
    if bad:
        raise SpecError(f"{where}: truth.{bad[0]}: not a parameter pdjax can calibrate; allowed: {', '.join(PARAMETERS)}")
    unfitted = sorted(set(table) - set(init))
    if unfitted:
        raise SpecError(f"{where}: truth.{unfitted[0]}: not calibrated ([parameters] has {', '.join(sorted(init))}): a "
                        "truth is compared with the fitted value; calibrate it or leave it out")
    return {k: _physical(f"{where}: truth.{k}", k, v) for k, v in table.items()}


def _read(path: Path) -> dict:
    from pdjax.paths import PathError, read_text

    try:
        return tomllib.loads(read_text(path, "calibration file").removeprefix("\ufeff"))  # a BOM: tomllib refuses it
    except PathError as e:
        raise SpecError(str(e)) from None
    except OSError as e:
        raise SpecError(f"{path}: cannot read: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not valid TOML: {e}") from None
    except RecursionError:  # tomllib reads nested tables and arrays by recursion
        raise SpecError(f"{path}: its TOML nests tables or arrays too deeply to read (hundreds of levels; a "
                        "calibration file has a few: [parameters] tables of numbers)") from None


def _scene(raw: dict, path: Path, overrides: list[str] | None) -> tuple[Scene, Path | None]:
    """The scene, and its file if it is one (an input the outputs must not overwrite)."""
    where = path.name
    scene_src = raw.get("scene", TOP_TABLE["scene"].default)
    if not isinstance(scene_src, str):
        raise SpecError(f"{where}: scene = {scene_src!r}: must be a built-in scene name or a TOML file")
    if scene_src not in builtin_scenes() and not Path(scene_src).is_absolute():
        scene_src = str(path.parent / scene_src)
    sets = raw.get("set", TOP_TABLE["set"].default)
    if not (isinstance(sets, list) and all(isinstance(s, str) for s in sets)):
        raise SpecError(f"{where}: set = {sets!r}: must be a list of 'key=value' strings")
    try:
        scene = load_scene(scene_src, list(sets) + list(overrides or []))
    except SceneError as e:
        raise SpecError(f"{where}: scene: {e}") from None
    return scene, (Path(scene_src) if Path(scene_src).is_file() else None)


def _model_options(raw: dict, where: str, scene: Scene) -> dict:
    """steps, gradient, jacobian, residuals, residual_steps, impact_points and survey, checked."""
    d = {k: f.default for k, f in TOP_TABLE.items()}
    steps = raw.get("steps")
    if steps is not None and not _positive_int(steps):
        raise SpecError(f"{where}: steps = {steps!r}: must be a positive integer")
    gradient = raw.get("gradient", d["gradient"])
    if gradient not in GRADIENTS:
        raise SpecError(f"{where}: gradient = {gradient!r}: must be 'frozen' or 'full'")
    jacobian = raw.get("jacobian", d["jacobian"])
    if jacobian not in JACOBIANS:
        raise SpecError(f"{where}: jacobian = {jacobian!r}: must be 'forward' or 'reverse'")

    residuals = raw.get("residuals", d["residuals"])
    if residuals not in RESIDUALS:
        raise SpecError(f"{where}: residuals = {residuals!r}: must be 'sharp' (fit the LAMMPS model) or 'smooth'")
    residual_steps = raw.get("residual_steps", d["residual_steps"])
    if not (residual_steps in ("settled", "end") or _positive_int(residual_steps)):
        raise SpecError(f"{where}: residual_steps = {residual_steps!r}: must be 'end' (the scene's run.steps), "
                        "'settled' (run until the radius holds) or a positive integer")
    if residuals == "smooth" and "residual_steps" in raw:
        raise SpecError(f"{where}: residual_steps = {residual_steps!r} needs residuals = 'sharp': with 'smooth' one "
                        "model gives residuals and Jacobian, over `steps`")

    has_sphere = scene.indenter is not None and scene.indenter.shape == "sphere"
    impact_points = raw.get("impact_points", DEFAULT_IMPACT_POINTS if has_sphere else "scene")
    if not (impact_points == "scene" or (_positive_int(impact_points) and impact_points <= MAX_IMPACT_POINTS)):
        raise SpecError(f"{where}: impact_points = {impact_points!r}: must be 'scene' (the scene's indenter centre) "
                        f"or an integer from 1 to {MAX_IMPACT_POINTS} (sphere centres at sub-lattice offsets)")
    if impact_points != "scene" and not has_sphere:
        raise SpecError(f"{where}: impact_points = {impact_points!r}: needs a sphere indenter, and scene "
                        f"{scene.name} has none; use impact_points = 'scene'")
    survey = raw.get("survey", d["survey"])
    if not (survey == "auto" or (isinstance(survey, int) and not isinstance(survey, bool)
                                 and 0 <= survey <= MAX_SURVEY)):
        raise SpecError(f"{where}: survey = {survey!r}: must be 'auto' (the global stage only where the local fit "
                        f"misfits) or an integer 0 to {MAX_SURVEY} (points of the global stage, in one batched call, "
                        "before the local fits; 0: none)")
    return dict(steps=steps, gradient=gradient, jacobian=jacobian, residuals=residuals,
                residual_steps=residual_steps, impact_points=impact_points, survey=survey)


def _parameters(raw: dict, where: str) -> tuple[dict[str, float], dict[str, tuple]]:
    """(init, bounds) of [parameters]; bounds only for the parameters that give lower or upper."""
    params = raw.get("parameters")
    if not isinstance(params, dict) or not params:
        raise SpecError(f"{where}: [parameters] is missing or empty: name what to calibrate, "
                        "e.g. s00 = { init = 0.0044 }")
    init, bounds = {}, {}
    for name, p in params.items():
        if name not in PARAMETERS:
            raise SpecError(f"{where}: parameters.{name}: not a parameter pdjax can calibrate; "
                            f"allowed: {', '.join(PARAMETERS)}")
        if isinstance(p, (int, float)) and not isinstance(p, bool):
            p = {"init": p}
        if not isinstance(p, dict) or "init" not in p:
            raise SpecError(f"{where}: parameters.{name} = {p!r}: must be a table with init (and optional lower, upper)")
        bad = sorted(set(p) - PARAMETER_FIELDS)
        if bad:
            raise SpecError(f"{where}: parameters.{name}.{bad[0]}: unknown; allowed: "
                            f"{', '.join(sorted(PARAMETER_FIELDS))}")
        init[name] = _num(f"{where}: parameters.{name}.init", p["init"])
        lo, hi = DEFAULT_BOUNDS.get(name, (-math.inf, math.inf))
        if "lower" in p or "upper" in p:
            lo = _num(f"{where}: parameters.{name}.lower", p.get("lower", lo))
            hi = _num(f"{where}: parameters.{name}.upper", p.get("upper", hi))
            _check_bounds(f"{where}: parameters.{name}", name, lo, hi)
            bounds[name] = (lo, hi)
        if not lo < init[name] < hi:
            raise SpecError(f"{where}: parameters.{name}.init = {init[name]!r}: must lie strictly inside its bounds "
                            f"({lo:g}, {hi:g})")
        _physical(f"{where}: parameters.{name}.init", name, init[name])  # a parameter without default bounds too
    return init, bounds


def _optimizer(raw: dict, where: str, residuals: str) -> dict[str, Any]:
    """[optimizer] with its defaults filled in (`OPTIMIZER_TABLE`), checked."""
    opt = dict(_table(where, "optimizer", raw.get("optimizer", {}), "[optimizer] with max_iter = 20"))
    bad = sorted(set(opt) - OPTIMIZER_FIELDS)
    if bad:
        raise SpecError(f"{where}: optimizer.{bad[0]}: unknown; allowed: {', '.join(sorted(OPTIMIZER_FIELDS))}")
    opt.setdefault("method", OPTIMIZER_TABLE["method"].default)
    if opt["method"] not in METHODS:
        raise SpecError(f"{where}: optimizer.method = {opt['method']!r}: must be one of {', '.join(METHODS)}")
    # Sharp residuals are rough below ~1 % of s00 (studies/noise-floor/noise_floor.py): one derivative at the
    # start, then a trend through the points seen, and a trust radius kept wider than that roughness; smooth
    # residuals are smooth, so a fresh derivative every iteration.  docs/calibration.md, "Defaults".
    rough_defaults = SHARP_DEFAULTS if residuals == "sharp" else SMOOTH_DEFAULTS
    for k, v in rough_defaults.items():
        if k != "min_step" or opt["method"] == "levenberg-marquardt":
            opt.setdefault(k, v)
    for k, default in (("max_iter", OPTIMIZER_TABLE["max_iter"].default), ("jacobian_every", 1)):
        mi = opt.setdefault(k, default)
        if not (isinstance(mi, int) and not isinstance(mi, bool) and mi >= 0):
            raise SpecError(f"{where}: optimizer.{k} = {mi!r}: must be an integer >= 0")
    if opt.setdefault("rank", OPTIMIZER_TABLE["rank"].default) not in RANKS:
        raise SpecError(f"{where}: optimizer.rank = {opt['rank']!r}: must be one of {', '.join(RANKS)}")
    if opt.setdefault("uncertainty", OPTIMIZER_TABLE["uncertainty"].default) not in UNCERTAINTIES:
        raise SpecError(f"{where}: optimizer.uncertainty = {opt['uncertainty']!r}: must be one of "
                        f"{', '.join(UNCERTAINTIES)}")
    for k in ("learning_rate", "damping", "max_step", "min_step", "tol", "loss_tol", "roughness"):
        if k in opt:
            opt[k] = _num(f"{where}: optimizer.{k}", opt[k], positive=k in ("learning_rate", "max_step"), finite=True)
            if opt[k] < 0:
                raise SpecError(f"{where}: optimizer.{k} = {opt[k]!r}: must be >= 0")
    top = opt.get("max_step", OPTIMIZER_TABLE["max_step"].default)
    if opt["method"] == "levenberg-marquardt" and opt.get("min_step", 0.0) > top:
        raise SpecError(f"{where}: optimizer.min_step = {opt['min_step']!r}: must not exceed max_step = {top!r} "
                        "(the trust radius's floor and ceiling)")
    return opt


def _targets(raw: dict, where: str, init: dict[str, float]) -> list[Target]:
    """[[target]] rows as Targets: their fields checked, their parameters within range and not calibrated."""
    rows = raw.get("target")
    if not isinstance(rows, list) or not rows:
        raise SpecError(f"{where}: no [[target]] tables: give one per measurement (its parameters, e.g. speed, "
                        "and its perforation_radius in metres)")
    targets = []
    for i, t in enumerate(rows):
        tw = f"{where}: target {i + 1}"
        _table(tw, "the row", t, "[[target]] with speed = 300.0 and perforation_radius = 2.3e-3")
        bad = sorted(set(t) - TARGET_FIELDS - set(PARAMETERS))
        if bad:
            raise SpecError(f"{tw}: unknown field '{bad[0]}'; allowed: {', '.join(sorted(TARGET_FIELDS))} and the "
                            f"parameters {', '.join(PARAMETERS)}")
        _check_target_parameters(tw, t, init)
        ov = {k: _physical(f"{tw}: {k}", k, v) for k, v in t.items() if k in PARAMETERS}
        try:
            targets.append(Target(overrides=ov, **{k: v for k, v in t.items() if k in TARGET_FIELDS}))
        except (KeyError, ValueError) as e:
            raise SpecError(f"{tw}: {e.args[0] if e.args else e}") from None
    return targets


def _check_target_parameters(tw: str, t: dict, init: dict[str, float]) -> None:
    """A parameter is calibrated or set per target, not both; speed and indenter_velocity set the same thing."""
    both = sorted(set(t) & set(init))
    if both:
        raise SpecError(f"{tw}: {both[0]} = {t[both[0]]!r}: {both[0]} is calibrated ([parameters]), so a target cannot "
                        "set it; a parameter is either calibrated or set per target, not both")
    if "label" in t and not isinstance(t["label"], str):
        raise SpecError(f"{tw}: label = {t['label']!r}: must be a string")
    given = {"speed", "indenter_velocity"} & (set(t) | set(init))
    if len(given) == 2:
        raise SpecError(f"{tw}: speed and indenter_velocity both given (calibrated or set here): they set the same "
                        "velocity; give one")


def _check_survey(where: str, survey, init: dict[str, float]) -> None:
    """The global stage draws one Halton base per calibrated parameter (inverse.survey)."""
    from inverse.survey import PRIMES

    if survey != 0 and len(init) > len(PRIMES):
        raise SpecError(f"{where}: survey = {survey!r} with {len(init)} calibrated parameters: the global stage "
                        f"surveys at most {len(PRIMES)}; set survey = 0 (one local fit) or calibrate fewer")


def _check_horizons(where: str, targets: list[Target], scene: Scene, top: dict) -> None:
    """A model that stops earlier than the last step of an energy history has no value for its last window."""
    last = last_history_step(targets)
    if last > scene.run.max_steps:  # before the horizons' own checks, which would ask for steps >= last
        raise SpecError(f"{where}: history_steps reach step {last}: more than run.max_steps = {scene.run.max_steps} "
                        f"of scene {scene.name}; give steps of the scene's dt ({scene.run.dt:g} s) up to it, or raise "
                        "the guard (--set run.max_steps=N)")
    steps, residual_steps = top["steps"], top["residual_steps"]
    limits = [("steps", steps)] if steps is not None else []
    if top["residuals"] == "sharp":
        limits.append(("residual_steps", residual_steps) if isinstance(residual_steps, int)
                      else ("run.steps", scene.run.steps))
    for name, n in limits:
        if n < last:
            raise SpecError(f"{where}: {name} = {n}: an energy history reaches step {last} (history_steps), and the "
                            f"model must run that far; set {name} >= {last}"
                            + (" (--set run.steps=N)" if name == "run.steps" else ""))
    _check_step_limit(where, targets, scene, top)


def _check_step_limit(where: str, targets: list[Target], scene: Scene, top: dict) -> None:
    """The horizons obey the scene's step guard, run.max_steps, as pdjax run does (a typo such as 1e12 would
    otherwise run for years): steps, its default (hole_steps at the slowest speed) and residual_steps."""
    cap = scene.run.max_steps
    horizons = [("steps", top["steps"])] if top["steps"] is not None else \
        [("steps (its default: the scene's run.steps, or hole_steps at the slowest target speed)",
          default_steps(scene, targets))]
    if isinstance(top["residual_steps"], int):
        horizons.append(("residual_steps", top["residual_steps"]))
    for name, n in horizons:
        if n > cap:
            raise SpecError(f"{where}: {name} = {n}: more than run.max_steps = {cap} of scene {scene.name} "
                            f"({n * scene.run.dt:.3g} s of simulated time); give at most {cap}, or raise the guard "
                            "(--set run.max_steps=N) to run this long")


def _output(raw: dict, path: Path) -> tuple[Path, Path]:
    out = _table(path.name, "output", raw.get("output", {}), '[output] with history = "fit.json"')
    bad = sorted(set(out) - OUTPUT_FIELDS)
    if bad:
        raise SpecError(f"{path.name}: output.{bad[0]}: unknown; allowed: {', '.join(sorted(OUTPUT_FIELDS))}")
    for key in ("history", "plot"):
        if key in out and not (isinstance(out[key], str) and out[key].strip()):
            raise SpecError(f"{path.name}: output.{key} = {out[key]!r}: must be a file name (a non-empty string)")
    return Path(out.get("history", f"{path.stem}-history.json")), Path(out.get("plot", f"{path.stem}.png"))


# what each output is written as: the history is JSON whatever its name, the plot the image its suffix names
OUTPUT_SUFFIXES = {"history": (".json",), "plot": (".png", ".pdf", ".svg", ".jpg", ".jpeg")}
_OUTPUT_KIND = {"history": "the fit's history, written as JSON",
                "plot": "the plot, an image of the type its suffix names"}


def check_output_name(path: str | Path, what: str, key: str) -> None:
    """``path`` names a file (not a folder) of the kind output ``key`` ("history" or "plot") writes, so that a
    finished fit is not written to a folder, nor as JSON into a file named .h5; `pdjax.paths.PathError`
    names the option ``what``, the path and a name that would do."""
    from pdjax.paths import PathError

    p, allowed = Path(path), OUTPUT_SUFFIXES[key]
    example = {"history": "fit-history.json", "plot": "fit.png"}[key]
    if p.is_dir():
        raise PathError(f"{what}: {str(p)!r} is a directory; give a file name inside it, e.g. {str(p / example)!r}")
    if p.suffix.lower() not in allowed:
        fix = str(p.with_suffix(allowed[0])) if p.name not in ("", ".", "..") else example
        raise PathError(f"{what}: {str(p)!r}: {_OUTPUT_KIND[key]}, needs a name ending in {' or '.join(allowed)}, e.g. "
                        f"{fix!r}")


def default_steps(scene: Scene, targets: list[Target]) -> int:
    """The horizon of a calibration: the scene's run.steps, or, when the targets vary the speed of a
    sphere indenter, `pdjax.forward.hole_steps` at the slowest of them (the radius has settled then,
    and a longer run only makes gradients less useful)."""
    from pdjax.forward import hole_steps

    speeds = [t.overrides["speed"] for t in targets if "speed" in t.overrides]
    if speeds and len(speeds) < len(targets) and scene.indenter is not None:
        speeds.append(math.hypot(*scene.indenter.velocity))
    if speeds and scene.indenter is not None and scene.indenter.shape == "sphere":
        return max(hole_steps(scene, min(speeds)), last_history_step(targets))
    return scene.run.steps


def residual_horizon(spec: Spec) -> tuple[int, list[int]]:
    """(steps the sharp model starts from, the earliest step each target's hole can count as settled)
    of ``spec.residual_steps``: 'settled' and 'end' start from the scene's run.steps (the cap), a
    number from itself.  A hole is not final before the sphere has cleared the plate (`hole_steps`
    at the target's speed, margin 1; without a sphere, from step 0), nor before the last step of the
    target's energy history."""
    from pdjax.forward import hole_steps

    rs, scene = spec.residual_steps, spec.scene
    cap = rs if isinstance(rs, int) else scene.run.steps
    history = [t.history_steps[-1] if t.history_steps else 0 for t in spec.targets]  # settled runs must reach it
    if scene.indenter is None or scene.indenter.shape != "sphere":
        return cap, history
    return cap, [max(hole_steps(scene, t.overrides.get("speed"), margin=1.0), h)
                 for t, h in zip(spec.targets, history)]


# --- the tables as a reference page: docs/calibration-file.md -----------------------------------------
SCHEMA_DOC_COMMAND = "python -m inverse.spec > docs/calibration-file.md"
EXAMPLE = '''scene = "plate-impact"

[parameters]
s00 = { init = 0.004389 }
alpha = { init = 0.325 }

[truth]
s00 = 0.00627
alpha = 0.25

[[target]]
speed = 200.0
perforation_radius = 2.99131e-3

[[target]]
speed = 300.0
perforation_radius = 2.09164e-3

[[target]]
speed = 400.0
perforation_radius = 1.81163e-3
'''  # examples/twin.toml without its comments (tests/test_spec_doc.py checks that they agree)


def schema_markdown() -> str:
    """The calibration file's fields (`FIELDS`) as a Markdown reference: every table and field with its type
    or allowed values, default and description, and an example.  ``python -m inverse.spec`` prints it;
    docs/calibration-file.md holds it."""
    from pdjax.scene import default_markdown, text_markdown

    lines = ["# Calibration file reference", "",
             f"*Generated from the tables in `inverse/spec.py` (`inverse.spec.schema_markdown`); do not edit, "
             f"regenerate with `{SCHEMA_DOC_COMMAND}`.*", "",
             "Every field of a calibration file (TOML: `pdjax calibrate FILE.toml`, `inverse.load_spec`), by table: "
             "the scene, the parameters to fit with their starting values and the measurements to fit them to. "
             "A field left out takes its default; a **required** one must be given; `[parameters]` and at least "
             "one `[[target]]` are required, the other tables are optional; a `[[table]]` is a list, one table per "
             "entry. Lengths are metres, as everywhere in pdjax. `pdjax calibrate FILE.toml --set TABLE.FIELD=VALUE` "
             "overrides a field of the scene (docs/scenes.md), after the file's `set`. Why the defaults are what "
             "they are: docs/calibration.md, \"Defaults\"."]
    for name, fields in FIELDS.items():
        title = "top level (no table)" if not name else f"[[{name}]]" if name in SECTIONS_LIST else f"[{name}]"
        lines += ["", f"## {title}", ""]
        if name in SECTION_NOTES:
            lines += [SECTION_NOTES[name], ""]
        lines += ["| field | type | default | description |", "|---|---|---|---|"]
        for key, f in fields.items():
            default = f.default if isinstance(f.default, Derived) else default_markdown(f.default)
            lines.append(f"| `{key}` | {text_markdown(f.type)} | {default} | {text_markdown(f.text)} |")
    lines += ["", "## Example", "",
              "`examples/twin.toml` without its comments: a twin experiment with every default, nothing but the "
              "scene, the starting values, the true values and three measured radii "
              "(`pdjax calibrate examples/twin.toml`).", "", "```toml", *EXAMPLE.splitlines(), "```"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # python -m inverse.spec: the package's own copy of this module, not this __main__ one
    from inverse import spec as _spec

    print(_spec.schema_markdown(), end="")
