"""``pdjax calibrate TARGETS.toml``: fit, print progress and the result, write the history and a plot."""

from __future__ import annotations

import contextlib
import os
import sys
import time


def build_models(spec):
    """(the smooth forward that gives the Jacobian, the sharp reference that gives the residuals or None)
    of a calibration file (`inverse.spec.load_spec`), as ``pdjax calibrate`` runs them."""
    import pdjax
    from inverse.spec import default_steps, residual_horizon
    from pdjax import smooth_metrics
    from pdjax.forward import make_forward

    sim = pdjax.setup(spec.scene)
    steps = spec.steps or default_steps(spec.scene, spec.targets)
    alpha = True if "alpha" in spec.init else None
    fwd = make_forward(sim, steps=steps, damage="smooth", alpha=alpha, gradient=spec.gradient)
    ref = None
    if spec.residuals == "sharp":
        ref = make_forward(sim, steps=residual_horizon(spec)[0], damage="sharp", alpha=alpha,
                           temperatures=smooth_metrics.Temperatures(0.0, 0.0, 0.0))
    return fwd, ref


def calibrate_spec(spec, fwd, ref=None, *, targets=None, max_iter: int | None = None, callback=None):
    """Fit as ``pdjax calibrate`` does: the file's parameters, start, bounds, optimiser and options, on the
    models of `build_models`; ``targets`` (default the file's) and ``max_iter`` replace the file's. Returns
    the `inverse.Result`; raises `inverse.CalibrationError` or `pdjax.forward.ForwardError` if it stops."""
    from inverse.calibrate import calibrate

    opt = spec.optimizer
    return calibrate(fwd, spec.targets if targets is None else targets, spec.init, spec.make_optimizer(),
                     bounds=spec.bounds or None, max_iter=opt["max_iter"] if max_iter is None else max_iter,
                     tol=opt.get("tol", 1e-3), loss_tol=opt.get("loss_tol", 0.0), jacobian=spec.jacobian,
                     jacobian_every=opt["jacobian_every"], roughness=opt.get("roughness", 0.02), rank=opt["rank"],
                     callback=callback, reference=ref, impact_points=spec.impact_points,
                     uncertainty=opt["uncertainty"])


def run_calibration(path: str, overrides: list[str], max_iter: int | None = None, history: str | None = None,
                    plot: str | None = None, quiet: bool = False) -> int:
    """``pdjax calibrate``: 0 fitted, 2 bad input, 3 the fit stopped.  Under `pdjax.distributed` every
    process runs it and only the first prints to stdout and writes the history and the plot."""
    from pdjax.distributed import is_primary

    if is_primary():
        return _calibration(path, overrides, max_iter, history, plot, quiet, write=True)
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        return _calibration(path, overrides, max_iter, history, plot, True, write=False)


def _calibration(path, overrides, max_iter, history, plot, quiet, write: bool) -> int:
    from inverse.calibrate import CalibrationError
    from inverse.report import plot_history, summary
    from inverse.spec import SpecError, load_spec, residual_horizon
    from inverse.targets import thetas as target_thetas
    from pdjax.forward import ForwardError
    from pdjax.scene import SceneError

    from pdjax.paths import PathError, output_file

    try:
        spec = load_spec(path, overrides)
        history_path = history or spec.history
        plot_path = plot or spec.plot
        if write:  # before the fit: a finished fit that cannot be written is lost
            h_opt = "--history" if history else "output.history"
            output_file(history_path, h_opt, inputs=[path])
            output_file(plot_path, "--plot" if plot else "output.plot", inputs=[path], others=[(h_opt, history_path)])
        fwd, ref = build_models(spec)
        steps = fwd.steps
        cap, earliest = residual_horizon(spec)
    except (SpecError, SceneError, PathError, ValueError, KeyError) as e:
        print(f"pdjax: error: {e.args[0] if e.args else e}", file=sys.stderr)
        return 2
    if ref is not None and spec.residual_steps == "settled":
        # the residuals compare settled holes: run the sharp model at the start until every target's
        # radius holds (these runs also size its contact list)
        t_settle = time.perf_counter()
        first = None if spec.impact_points == "scene" else ref.impact_centers(1)  # each target's first impact point
        thetas = target_thetas(spec.init, spec.targets, first)
        try:
            ref, settling = ref.settle(thetas, cap=cap, earliest=earliest)
        except ForwardError as e:
            print(f"pdjax: calibration stopped: {e.args[0] if e.args else e}", file=sys.stderr)
            return 3
        print(f"residual horizon: {settling.describe()} [{time.perf_counter() - t_settle:.1f} s]")
        if not settling.settled:
            print(f"WARNING: a hole still changed at step {cap} (the scene's run.steps): its residual is read "
                  "before it settles; raise run.steps with --set run.steps=N", file=sys.stderr)
    opt = spec.optimizer
    horizons = (f"residuals of the sharp model over {ref.steps} steps, Jacobian of the smooth one over {steps}"
                if ref is not None else f"residuals and Jacobian of the smooth model over {steps} steps")
    k = spec.impact_points
    points = ("the scene's impact point" if k == "scene" else
              f"the mean over {k} impact point{'s' if k > 1 else ''} at sub-lattice offsets (pdjax.impact_points)")
    print(f"calibrating {', '.join(sorted(spec.init))} of scene {spec.scene.name} ({fwd.model.n} nodes) against "
          f"{len(spec.targets)} targets, each {points}: {horizons} (w = {spec.scene.damage.width:g}, "
          f"{spec.gradient} gradient, {spec.jacobian} mode); {opt['method']}")
    t0 = time.perf_counter()
    names = sorted(spec.init)

    def progress(h):
        ps = "  ".join(f"{n} {h.params[n]:.6g}" for n in names)
        if h.jacobian == "probe":
            print(f"probe     loss {h.loss:10.4g}  {ps}  {h.wall_s:6.1f} s (total {time.perf_counter() - t0:6.1f} s)  "
                  f"{h.note}", flush=True)
            return
        tag = "" if h.improved else "  (no improvement)"
        print(f"iter {h.iteration:3d}  loss {h.loss:10.4g}  {ps}  |grad| {h.grad_norm:9.3g}  "
              f"{h.wall_s:6.1f} s (total {time.perf_counter() - t0:6.1f} s){tag}{'  ' + h.note if h.note else ''}",
              flush=True)

    try:
        res = calibrate_spec(spec, fwd, ref, max_iter=max_iter, callback=None if quiet else progress)
    except (CalibrationError, ForwardError, ValueError, KeyError) as e:
        print(f"pdjax: calibration stopped: {e.args[0] if e.args else e}", file=sys.stderr)
        return 3
    print(summary(res, spec.truth))
    res.settings["scene"] = spec.scene.name
    res.settings["truth"] = spec.truth
    if write:
        print(f"  history: {res.save(history_path)}")
        print(f"  plot: {plot_history(res, plot_path, spec.truth)}")
    return 0
