"""``pdjax calibrate TARGETS.toml``: fit (`inverse.fit`), print progress and the result, write the history
and a plot."""

from __future__ import annotations

import contextlib
import os
import sys
import time


def run_calibration(path: str, overrides: list[str], max_iter: int | None = None, history: str | None = None,
                    plot: str | None = None, quiet: bool = False) -> int:
    """``pdjax calibrate``: 0 fitted, 2 bad input, 3 the fit stopped.  Under `pdjax.distributed` every
    process runs it and only the first prints to stdout and writes the history and the plot."""
    from pdjax.distributed import is_primary

    if is_primary():
        return _calibration(path, overrides, max_iter, history, plot, quiet, write=True)
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        return _calibration(path, overrides, max_iter, history, plot, True, write=False)


def _log(line: str) -> None:
    print(line, file=sys.stderr if line.startswith("WARNING:") else sys.stdout, flush=True)


def progress_printer(names: list[str], max_iter: int):
    """The callback that prints one line per evaluation: the time so far, and after the first iteration
    (compiling, the Jacobian) a bound on the time left at the pace of the iterations since (the fit may
    converge sooner; the uncertainty's probes after the last iteration are not counted)."""
    t0 = time.perf_counter()
    since = []  # wall times of the iterations after the first

    def left(h) -> str:
        if h.iteration >= 1:
            since.append(h.wall_s)
        remaining = max_iter - h.iteration
        if not since or remaining <= 0:
            return ""
        return f", at most {remaining * sum(since) / len(since):.0f} s left"

    def progress(h):
        ps = "  ".join(f"{n} {h.params[n]:.6g}" for n in names)
        total = f"{h.wall_s:6.1f} s (total {time.perf_counter() - t0:6.1f} s"
        if h.jacobian in ("probe", "map"):
            print(f"{h.jacobian:9s} loss {h.loss:10.4g}  {ps}  {total})  {h.note}", flush=True)
            return
        tag = "" if h.improved else "  (no improvement)"
        print(f"iter {h.iteration:3d}  loss {h.loss:10.4g}  {ps}  |grad| {h.grad_norm:9.3g}  {total}{left(h)}){tag}"
              f"{'  ' + h.note if h.note else ''}", flush=True)

    return progress


def _calibration(path, overrides, max_iter, history, plot, quiet, write: bool) -> int:
    from inverse.calibrate import CalibrationError
    from inverse.fit import build_models, check_outputs, fit, save
    from inverse.report import summary
    from inverse.spec import SpecError, load_spec
    from pdjax.forward import ForwardError
    from pdjax.paths import PathError
    from pdjax.scene import SceneError

    try:
        if max_iter is not None and not (isinstance(max_iter, int) and max_iter >= 0):
            raise SpecError(f"--max-iter = {max_iter!r}: must be an integer >= 0 (the most updates; 0: evaluate the "
                            "start only)")
        spec = load_spec(path, overrides)
        if write:  # before the fit: a finished fit that cannot be written is lost
            check_outputs(spec, history, plot)
        models = build_models(spec)
    except (SpecError, SceneError, PathError, ValueError, KeyError) as e:
        print(f"pdjax: error: {e.args[0] if e.args else e}", file=sys.stderr)
        return 2
    iterations = spec.optimizer["max_iter"] if max_iter is None else max_iter
    try:
        callback = None if quiet else progress_printer(sorted(spec.init), iterations)
        res = fit(spec, models=models, max_iter=max_iter, callback=callback, log=_log)
    except (CalibrationError, ForwardError, ValueError, KeyError) as e:
        print(f"pdjax: calibration stopped: {e.args[0] if e.args else e}", file=sys.stderr)
        return 3
    print(summary(res, spec.truth))
    if write:
        try:
            h, p = save(res, spec, history, plot)
        except (OSError, PathError) as e:  # checked before the fit; a disk that filled up since
            why = f"{e.filename}: {e.strerror}" if isinstance(e, OSError) and e.strerror else str(e)
            print(f"pdjax: error: the fit is done (its result above) but its files could not be written ({why}); "
                  "free the place, or give --history/--plot elsewhere, and rerun", file=sys.stderr)
            return 2
        print(f"  history: {h}")
        print(f"  plot: {p}")
    return 0
