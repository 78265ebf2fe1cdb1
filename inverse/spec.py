"""A calibration described in a TOML file (``pdjax calibrate TARGETS.toml``).

    scene = "plate-impact"                 # built-in scene or a scene TOML file (relative to this file)
    set = ["damage.width=0.1"]             # scene overrides, as with pdjax run --set
    steps = 316                            # optional: the smooth model's horizon (its Jacobian);
                                           # default: inverse.spec.default_steps
    residual_steps = "end"                 # the sharp model's horizon (the residuals): "end" (default:
                                           # the scene's run.steps, the state a measured hole is in),
                                           # "settled" (until the radius holds for 100 steps, capped
                                           # there; see docs/calibration.md before using it) or a number
    gradient = "frozen"                    # "frozen" (default, bounded over long runs) or "full"
    jacobian = "forward"                   # "forward" (jax.jacfwd, default) or "reverse"
    residuals = "sharp"                    # the model fitted: "sharp" (LAMMPS semantics, default) or
                                           # "smooth"; the Jacobian always comes from the smooth model
    impact_points = 4                      # the model's radius: the mean over this many sphere centres
                                           # at sub-lattice offsets (default DEFAULT_IMPACT_POINTS with a
                                           # sphere indenter), or "scene": the scene's own centre only
                                           # (to match radii of runs centred on a lattice column)

    [parameters]                           # what is calibrated, its start and optional bounds
    s00 = { init = 0.0044 }
    alpha = { init = 0.175, lower = 0.0, upper = 1.0 }

    [optimizer]                            # all optional
    method = "levenberg-marquardt"         # or "adam", "sgd" (optax), with learning_rate
    max_iter = 20
    tol = 1e-3
    jacobian_every = 0                     # differentiate every k-th iteration (0: only at the start);
    roughness = 0.1                        # in between, a trend fitted over points ~3 x roughness apart
    min_step = 0.1                         # levenberg-marquardt: floor of the trust radius
                                           # (these three: SHARP_DEFAULTS; SMOOTH_DEFAULTS with
                                           # residuals = "smooth")
    rank = "auto"                          # points ranked by the "trend"'s loss or the "loss" computed
                                           # (auto: trend with an impact-point ensemble)
    uncertainty = "auto"                   # "linear" covariance, or "probe" its long axis with the loss
                                           # (auto: probe when ranked by the trend)

    [output]                               # optional; default <file stem>-history.json and .png
    history = "fit-history.json"
    plot = "fit.png"

    [truth]                                # optional: known values (twin experiments) for errors and plots
    s00 = 0.00627

    [[target]]                             # one per experiment
    speed = 200.0                          # parameters of this experiment (pdjax.forward.PARAMETERS)
    perforation_radius = 3.25e-3           # metres; and/or back_face_deflection (m), ejected_fraction,
                                           # mean_damage (fractions; their sigmas ejected_sigma,
                                           # damage_sigma), absorbed_energy (J; energy_sigma)
    absorbed_energy_history = [0.18, 2.2, 6.4]  # optional: the indenter's work so far (J) at each of
    history_steps = [28, 56, 84]           # these time steps (of the scene's dt); one residual per
                                           # window between them (history_sigma: J, one or a list)
    radius_sigma = 2e-5                    # optional uncertainties (metres); an omitted radius_sigma
                                           # is the model's own: its ensemble's standard error (at
                                           # least one lattice column, inverse.targets.sigmas)
    label = "200 m/s"

Lengths are metres, as everywhere in pdjax.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optax

from inverse.optimizers import levenberg_marquardt
from inverse.targets import METRICS, SIGMA_FIELD, Target, last_history_step
from inverse.uncertainty import UNCERTAINTIES
from pdjax.forward import PARAMETERS
from pdjax.scene import Scene, SceneError, builtin_scenes, load_scene

TOP = {"scene", "set", "steps", "residual_steps", "gradient", "jacobian", "residuals", "impact_points", "parameters",
       "optimizer", "output", "truth", "target"}
TARGET_FIELDS = set(METRICS) | set(SIGMA_FIELD.values()) | {"label", "history_steps"}
OPTIMIZER_FIELDS = {"method", "learning_rate", "damping", "max_step", "max_iter", "tol", "loss_tol", "jacobian_every",
                    "roughness", "min_step", "rank", "uncertainty"}
RANKS = ("auto", "trend", "loss")
METHODS = ("levenberg-marquardt", "adam", "sgd")
DEFAULT_IMPACT_POINTS = 4  # benchmarks/ensemble_floor.py: precision per CPU-second (docs/calibration.md)
MAX_IMPACT_POINTS = 64
# optimiser defaults per residual model (the optimizer table overrides each)
SHARP_DEFAULTS = {"jacobian_every": 0, "roughness": 0.1, "min_step": 0.1}
SMOOTH_DEFAULTS = {"jacobian_every": 1, "roughness": 0.02, "min_step": 0.0}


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

    def make_optimizer(self) -> optax.GradientTransformation:
        o = self.optimizer
        if o["method"] == "levenberg-marquardt":
            return levenberg_marquardt(damping=o.get("damping", 1e-3), max_step=o.get("max_step", 0.5),
                                       min_step=o.get("min_step", 0.0))
        lr = o.get("learning_rate", 0.05)
        return optax.adam(lr) if o["method"] == "adam" else optax.sgd(lr)


def _num(where: str, v, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(float(v)):
        raise SpecError(f"{where} = {v!r}: must be a number")
    if positive and not v > 0:
        raise SpecError(f"{where} = {v!r}: must be > 0")
    return float(v)


def load_spec(path: str | Path, overrides: list[str] | None = None) -> Spec:
    """Read and check a calibration file; ``overrides`` are extra scene overrides (``--set``)."""
    from pdjax.paths import PathError, read_text

    path = Path(path)
    try:
        raw = tomllib.loads(read_text(path, "calibration file"))
    except PathError as e:
        raise SpecError(str(e)) from None
    except OSError as e:
        raise SpecError(f"{path}: cannot read: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not valid TOML: {e}") from None
    where = path.name
    unknown = sorted(set(raw) - TOP)
    if unknown:
        raise SpecError(f"{where}: unknown field '{unknown[0]}'; allowed: {', '.join(sorted(TOP))}")
    scene_src = raw.get("scene", "plate-impact")
    if not isinstance(scene_src, str):
        raise SpecError(f"{where}: scene = {scene_src!r}: must be a built-in scene name or a TOML file")
    if scene_src not in builtin_scenes() and not Path(scene_src).is_absolute():
        scene_src = str(path.parent / scene_src)
    sets = raw.get("set", [])
    if not (isinstance(sets, list) and all(isinstance(s, str) for s in sets)):
        raise SpecError(f"{where}: set = {sets!r}: must be a list of 'key=value' strings")
    try:
        scene = load_scene(scene_src, list(sets) + list(overrides or []))
    except SceneError as e:
        raise SpecError(f"{where}: scene: {e}") from None
    steps = raw.get("steps")
    if steps is not None and not (isinstance(steps, int) and not isinstance(steps, bool) and steps > 0):
        raise SpecError(f"{where}: steps = {steps!r}: must be a positive integer")
    gradient = raw.get("gradient", "frozen")
    if gradient not in ("frozen", "full"):
        raise SpecError(f"{where}: gradient = {gradient!r}: must be 'frozen' or 'full'")
    jacobian = raw.get("jacobian", "forward")
    if jacobian not in ("forward", "reverse"):
        raise SpecError(f"{where}: jacobian = {jacobian!r}: must be 'forward' or 'reverse'")

    residuals = raw.get("residuals", "sharp")
    if residuals not in ("sharp", "smooth"):
        raise SpecError(f"{where}: residuals = {residuals!r}: must be 'sharp' (fit the LAMMPS model) or 'smooth'")
    residual_steps = raw.get("residual_steps", "end")
    if not (residual_steps in ("settled", "end") or (isinstance(residual_steps, int)
                                                      and not isinstance(residual_steps, bool) and residual_steps > 0)):
        raise SpecError(f"{where}: residual_steps = {residual_steps!r}: must be 'end' (the scene's run.steps), "
                        "'settled' (run until the radius holds) or a positive integer")
    if residuals == "smooth" and "residual_steps" in raw:
        raise SpecError(f"{where}: residual_steps = {residual_steps!r} needs residuals = 'sharp': with 'smooth' one "
                        "model gives residuals and Jacobian, over `steps`")

    has_sphere = scene.indenter is not None and scene.indenter.shape == "sphere"
    impact_points = raw.get("impact_points", DEFAULT_IMPACT_POINTS if has_sphere else "scene")
    if not (impact_points == "scene" or (isinstance(impact_points, int) and not isinstance(impact_points, bool)
                                         and 1 <= impact_points <= MAX_IMPACT_POINTS)):
        raise SpecError(f"{where}: impact_points = {impact_points!r}: must be 'scene' (the scene's indenter centre) "
                        f"or an integer from 1 to {MAX_IMPACT_POINTS} (sphere centres at sub-lattice offsets)")
    if impact_points != "scene" and not has_sphere:
        raise SpecError(f"{where}: impact_points = {impact_points!r}: needs a sphere indenter, and scene "
                        f"{scene.name} has none; use impact_points = 'scene'")

    params = raw.get("parameters")
    if not isinstance(params, dict) or not params:
        raise SpecError(f"{where}: [parameters] is missing or empty: name what to calibrate, "
                        "e.g. s00 = {{ init = 0.0044 }}")
    init, bounds = {}, {}
    for name, p in params.items():
        if name not in PARAMETERS:
            raise SpecError(f"{where}: parameters.{name}: not a parameter pdjax can calibrate; "
                            f"allowed: {', '.join(PARAMETERS)}")
        if isinstance(p, (int, float)) and not isinstance(p, bool):
            p = {"init": p}
        if not isinstance(p, dict) or "init" not in p:
            raise SpecError(f"{where}: parameters.{name} = {p!r}: must be a table with init (and optional lower, upper)")
        bad = sorted(set(p) - {"init", "lower", "upper"})
        if bad:
            raise SpecError(f"{where}: parameters.{name}.{bad[0]}: unknown; allowed: init, lower, upper")
        init[name] = _num(f"{where}: parameters.{name}.init", p["init"])
        from inverse.transforms import DEFAULT_BOUNDS
        lo, hi = DEFAULT_BOUNDS.get(name, (-math.inf, math.inf))
        if "lower" in p or "upper" in p:
            lo = _num(f"{where}: parameters.{name}.lower", p.get("lower", lo))
            hi = _num(f"{where}: parameters.{name}.upper", p.get("upper", hi))
            if not lo < hi:
                raise SpecError(f"{where}: parameters.{name}: lower = {lo!r}, upper = {hi!r}: need lower < upper")
            bounds[name] = (lo, hi)
        if not lo < init[name] < hi:
            raise SpecError(f"{where}: parameters.{name}.init = {init[name]!r}: must lie strictly inside its bounds "
                            f"({lo:g}, {hi:g})")

    opt = dict(raw.get("optimizer", {}))
    bad = sorted(set(opt) - OPTIMIZER_FIELDS)
    if bad:
        raise SpecError(f"{where}: optimizer.{bad[0]}: unknown; allowed: {', '.join(sorted(OPTIMIZER_FIELDS))}")
    opt.setdefault("method", "levenberg-marquardt")
    if opt["method"] not in METHODS:
        raise SpecError(f"{where}: optimizer.method = {opt['method']!r}: must be one of {', '.join(METHODS)}")
    # Sharp residuals are rough below ~1 % of s00 (benchmarks/noise_floor.py): one derivative at the start,
    # then a trend through the points seen, and a trust radius kept wider than that roughness; smooth
    # residuals are smooth, so a fresh derivative every iteration.  docs/calibration.md, "Defaults".
    rough_defaults = SHARP_DEFAULTS if residuals == "sharp" else SMOOTH_DEFAULTS
    for k, v in rough_defaults.items():
        if k != "min_step" or opt["method"] == "levenberg-marquardt":
            opt.setdefault(k, v)
    for k, default in (("max_iter", 20), ("jacobian_every", 1)):
        mi = opt.setdefault(k, default)
        if not (isinstance(mi, int) and not isinstance(mi, bool) and mi >= 0):
            raise SpecError(f"{where}: optimizer.{k} = {mi!r}: must be an integer >= 0")
    if opt.setdefault("rank", "auto") not in RANKS:
        raise SpecError(f"{where}: optimizer.rank = {opt['rank']!r}: must be one of {', '.join(RANKS)}")
    if opt.setdefault("uncertainty", "auto") not in UNCERTAINTIES:
        raise SpecError(f"{where}: optimizer.uncertainty = {opt['uncertainty']!r}: must be one of "
                        f"{', '.join(UNCERTAINTIES)}")
    for k in ("learning_rate", "damping", "max_step", "min_step", "tol", "loss_tol", "roughness"):
        if k in opt:
            opt[k] = _num(f"{where}: optimizer.{k}", opt[k], positive=k in ("learning_rate", "max_step"))
            if opt[k] < 0:
                raise SpecError(f"{where}: optimizer.{k} = {opt[k]!r}: must be >= 0")

    rows = raw.get("target")
    if not isinstance(rows, list) or not rows:
        raise SpecError(f"{where}: no [[target]] tables: give one per measurement (its parameters, e.g. speed, "
                        "and its perforation_radius in metres)")
    targets = []
    for i, t in enumerate(rows):
        tw = f"{where}: target {i + 1}"
        bad = sorted(set(t) - TARGET_FIELDS - set(PARAMETERS))
        if bad:
            raise SpecError(f"{tw}: unknown field '{bad[0]}'; allowed: {', '.join(sorted(TARGET_FIELDS))} and the "
                            f"parameters {', '.join(PARAMETERS)}")
        ov = {k: _num(f"{tw}: {k}", v) for k, v in t.items() if k in PARAMETERS}
        try:
            targets.append(Target(overrides=ov, **{k: v for k, v in t.items() if k in TARGET_FIELDS}))
        except (KeyError, ValueError) as e:
            raise SpecError(f"{tw}: {e.args[0] if e.args else e}") from None

    last = last_history_step(targets)  # a model that stops earlier has no value for the last window
    limits = [("steps", steps)] if steps is not None else []
    if residuals == "sharp":
        limits.append(("residual_steps", residual_steps) if isinstance(residual_steps, int)
                      else ("run.steps", scene.run.steps))
    for name, n in limits:
        if n < last:
            raise SpecError(f"{where}: {name} = {n}: an energy history reaches step {last} (history_steps), and the "
                            f"model must run that far; set {name} >= {last}"
                            + (" (--set run.steps=N)" if name == "run.steps" else ""))

    out = raw.get("output", {})
    bad = sorted(set(out) - {"history", "plot"})
    if bad:
        raise SpecError(f"{where}: output.{bad[0]}: unknown; allowed: history, plot")
    history = Path(out.get("history", f"{path.stem}-history.json"))
    plot = Path(out.get("plot", f"{path.stem}.png"))
    truth = {k: _num(f"{where}: truth.{k}", v) for k, v in raw.get("truth", {}).items()}
    return Spec(path=path, scene=scene, steps=steps, residual_steps=residual_steps, impact_points=impact_points,
                gradient=gradient,
                jacobian=jacobian, residuals=residuals,
                init=init, bounds=bounds,
                targets=targets, optimizer=opt, history=history, plot=plot, truth=truth)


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
