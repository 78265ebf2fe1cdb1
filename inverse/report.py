"""Plots and tables of a calibration."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from inverse.targets import ENERGIES, LENGTHS, SERIES, row_names


def plot_history(result, path: str | Path, truth: Mapping[str, float] | None = None) -> Path:
    """`history_figure` saved as PNG (drawn off-screen, whatever matplotlib backend is active)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = history_figure(result, truth, pyplot=False)
    FigureCanvasAgg(fig)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def history_figure(result, truth: Mapping[str, float] | None = None, *, pyplot: bool = True):
    """Loss and each parameter against iteration, one panel each; ``truth`` draws known values (twin
    runs). Rejected (not improving) points are drawn hollow. ``pyplot=False`` makes a figure pyplot
    does not manage (nothing shows it, nothing keeps it alive)."""
    if pyplot:
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(4.2 * (1 + len(result.names)), 3.4))
    else:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(4.2 * (1 + len(result.names)), 3.4))
    axes = fig.subplots(1, 1 + len(result.names))
    h = result.history
    it = np.array([x.iteration for x in h])
    ok = np.array([x.improved for x in h])
    loss = np.array([x.loss for x in h])
    ax = axes[0]
    ax.semilogy(it, np.where(np.isfinite(loss), np.maximum(loss, 1e-300), np.nan), "-", color="0.6")
    ax.semilogy(it[ok], np.maximum(loss[ok], 1e-300), "o", color="C0")
    ax.semilogy(it[~ok], np.maximum(np.where(np.isfinite(loss[~ok]), loss[~ok], np.nan), 1e-300), "o", mfc="none", color="C0")
    ax.set(xlabel="iteration", ylabel="loss 0.5 sum((pred - meas) / sigma)^2", title="loss")
    for ax, n in zip(axes[1:], result.names):
        v = np.array([x.params[n] for x in h])
        ax.plot(it, v, "-", color="0.6")
        ax.plot(it[ok], v[ok], "o", color="C1")
        ax.plot(it[~ok], v[~ok], "o", mfc="none", color="C1")
        if truth and n in truth:
            ax.axhline(truth[n], color="k", ls="--", lw=1, label=f"true {truth[n]:g}")
            ax.legend()
        best, err = result.params[n], result.stderr[n]
        ax.set(xlabel="iteration", ylabel=n, title=f"{n} = {best:.4g} +- {err:.2g}")
    fig.tight_layout()
    return fig


def _value(metric: str, v: float, width: int = 0) -> str:
    """A length in mm, an energy in J, a fraction as it is."""
    if metric in LENGTHS:
        return f"{v * 1e3:{width}.4f} mm"
    return f"{v:{width}.5g} J " if metric in ENERGIES or metric in SERIES else f"{v:{width}.5f}   "


def _basin_lines(result) -> list[str]:
    """The global stage's basins (`inverse.search`): each one's fit, and a warning where several fit."""
    basins, why = result.settings.get("basins"), result.settings.get("global_stage")
    if not basins:
        return [f"  global stage {why}"] if why else []
    best, near = result.settings["best_basin"], result.settings["within_noise"]

    def one(k):
        b = basins[k]
        return (f"basin {k + 1}: " + ", ".join(f"{n} {b['params'][n]:.5g} +- {b['stderr'][n]:.2g}" for n in result.names)
                + f", loss {b['loss']:.4g}")

    lines = [f"  global stage run because {why}"] if why else []
    lines += [f"  survey of {len(result.settings['survey']['points'])} points, {len(basins)} basin"
              f"{'s' if len(basins) > 1 else ''} fitted; the result is basin {best + 1}'s"]
    if len(near) > 1:
        lines.append(f"  WARNING: {len(near)} basins fit within the noise (loss within the 95 % range of the best's, "
                     "parameters more than 2 sigma apart): the targets do not decide between")
        lines += [f"    {one(k)}" for k in near]
    else:
        lines += [f"    {one(k)}" for k in range(len(basins)) if k != best]
    return lines


def summary(result, truth: Mapping[str, float] | None = None) -> str:
    """The fitted parameters with uncertainties, the residual table and why it stopped, as text."""
    lines = [f"{'converged' if result.converged else 'stopped'} after {result.iterations} iterations "
             f"({result.reason}), {result.wall_s:.1f} s; loss {result.loss:.4g}"
             + (f" (the trend's: {result.settings['trend_loss']:.4g})"
                if np.isfinite(result.settings.get("trend_loss", np.nan)) else "")]
    for n in result.names:
        s = f"  {n:8s} = {result.params[n]:.6g} +- {result.stderr[n]:.2g}"
        if truth and n in truth:
            err = result.params[n] - truth[n]
            s += f"   (true {truth[n]:g}: error {err:+.3g}" + (f", {100 * err / truth[n]:+.2f} %)" if truth[n] else ")")
        lines.append(s)
    unc = result.settings.get("uncertainty", {})
    ens = unc.get("ensemble")
    if ens and any(ens["stderr"][n] > unc["linear_stderr"][n] * (1 + 1e-9) for n in result.names):
        lines.append(f"  the impact points' scatter, correlated between rows ({ens['dof']} degrees of freedom at "
                     f"{ens['points']} points), widens the linearised sigmas (" + ", ".join(
                         f"{n} {unc['linear_stderr'][n]:.2g} -> {ens['stderr'][n]:.2g}" for n in result.names) + ")")
    if unc.get("rule") == "probe":
        if unc["stretch"] > 1.0:
            lines.append(f"  the loss along the covariance's long axis rose by 2 only {unc['stretch']:.2g}x as far "
                         f"as the linearised sigmas say ({len(unc['probes'])} probe runs): sigmas widened along it"
                         + ("" if all(unc["closed"]) else "; the valley stays open past the last probe, so they are "
                            "lower bounds"))
        else:
            lines.append(f"  {len(unc['probes'])} probe runs confirm the linearised sigmas along the covariance's "
                         "long axis")
    if unc.get("rule") == "map":
        lines.append(_map_line(unc, result.names))
    lines += _basin_lines(result)
    ens = result.settings.get("impact_points", {})
    if ens.get("members", 1) > 1:
        lines.append(f"  the model's values are means over {ens['members']} impact points; each sigma is the measurement's "
                     "and the standard error of that mean (" + ", ".join(
                         _value(m, e) for (_, m, _, _), e in zip(result.rows, ens["model_stderr"])) + ") in quadrature")
    lines.append("  target                      metric                 measured      fitted    (fit-meas)/sigma")
    what = row_names(result.targets, result.rows) if result.targets else [m for _, m, _, _ in result.rows]
    for (i, m, v, s), p, name in zip(result.rows, result.predictions, what):
        label = result.targets[i].describe() if result.targets else str(i)
        lines.append(f"  {label:27s} {name:22s} {_value(m, v, 8)} {_value(m, p, 8)}   {(p - v) / s:+.2f}")
    return "\n".join(lines)


REGION_95 = 3.0  # 0.5 x the 95 % quantile of chi^2 with 2 degrees of freedom


def _map_line(unc: dict, names) -> str:
    """What the posterior map of the loss around the estimate did to the sigmas, and the span of the
    mapped points that the data do not rule out (loss within REGION_95 of the lowest)."""
    lin, widened = unc["linear_stderr"], unc.get("stderr", {})
    runs = len(unc["points"]) - 1
    what = ", ".join(f"{n} {lin[n]:.2g} -> {widened[n]:.2g}" for n in names if n in widened)
    line = f"  the loss mapped at {runs} points around the estimate gives the posterior's sigmas ({what})"
    scale = unc.get("misfit_scale", 1.0)
    if scale > 1.0:
        line += (f"; the fit misfits (its chi^2 outside the 95 % range), so the map reads the loss in units of "
                 f"chi^2 / (m - n) = {scale:.3g} (a quadratic loss's sigmas x {scale ** 0.5:.2f})")
    if not unc["closed"]:
        line += (f"; the loss has not risen by {4.5 * scale:.3g} at the map's edge in some direction, so they are "
                 "lower bounds")
    low = min(q["rise"] for q in unc["points"])
    within = [q for q in unc["points"] if q["rise"] - low <= REGION_95 * scale]
    ring = sum(q["sigmas"] > 0 for q in within)  # the estimate is the map's point at 0 sigmas
    if len(within) > 1:
        span = ", ".join(f"{n} {min(q['params'][n] for q in within):.4g}-{max(q['params'][n] for q in within):.4g}"
                         for n in names)
        also = "with the estimate, " if ring < len(within) else ""
        verb = "is" if ring == 1 else "are"
        line += (f"\n  {ring} of the {runs} mapped points {verb} within the 95 % region (loss within {REGION_95 * scale:.3g} "
                 f"of the lowest); {also}they span {span}")
    return line
