"""Pictures of a run: the damage map seen along the impact axis, a cross-section, an observable's trace.

Each helper draws one picture on a matplotlib Axes (a new figure when ``ax`` is None) and returns the
Axes, so notebooks compose them; they read a frame as `pdjax.output.h5md.read_frame` returns it and
series from the output file. `frame_figure` is the picture ``pdjax plot FILE.h5 --frame K`` writes.

    from pdjax import plot
    from pdjax.output.h5md import read_frame
    fr = read_frame("plate-impact.h5")           # the last frame
    plot.damage_map(fr); plot.side_view(fr); plot.view3d(fr); plot.trace("plate-impact.h5", "pressure")
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

AXES = "xyz"


def _axes(ax):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(5.0, 4.5))
    return ax


def _geometry(frame: dict) -> tuple[int, list[int], float, float]:
    """(impact axis, the two axes across it, spacing, thickness) from a frame's stored parameters."""
    p = frame["parameters"]
    axis = int(p.get("axis", 1))
    return axis, [d for d in range(3) if d != axis], float(p["spacing"]), float(p["thickness"])


def _cell_size(extent: np.ndarray, a: float) -> float:
    """Marker area (points^2) of a node about 0.7 of its lattice cell wide on an Axes about 4 in wide."""
    return float((0.7 * 72 * 4.0 * a / (np.ptp(extent) + a)) ** 2)


def _nodes(ax, frame: dict, which: np.ndarray, h: int, w: int, w_range: tuple[float, float], cmap: str,
           size: float | None) -> None:
    """Nodes ``which`` at their current positions, coordinate ``h`` across and ``w`` up (mm), coloured by
    damage, with a colour bar; across the plate's initial extent, ``w_range`` (m) up."""
    x, x0 = frame["position"], frame["reference_position"]
    a = _geometry(frame)[2]
    s = size if size is not None else _cell_size(x0[:, h], a)
    sc = ax.scatter(x[which, h] * 1e3, x[which, w] * 1e3, c=frame["damage"][which], s=s, cmap=cmap, vmin=0.0,
                    vmax=1.0, linewidths=0, rasterized=True)
    ax.set_xlim(1e3 * (x0[:, h].min() - a), 1e3 * (x0[:, h].max() + a))
    ax.set_ylim(1e3 * w_range[0], 1e3 * w_range[1])
    ax.set_aspect("equal")
    ax.set_xlabel(f"{AXES[h]} (mm)")
    ax.set_ylabel(f"{AXES[w]} (mm)")
    ax.figure.colorbar(sc, ax=ax, label="damage", shrink=0.8)


def damage_map(frame: dict, ax=None, *, cmap: str = "viridis", size: float | None = None):
    """The plate seen from the indenter's side: every node at its current in-plane position, coloured by
    damage, the nodes nearest the viewer drawn last; the view is the plate's initial extent (debris
    flying beyond it is cut off)."""
    ax = _axes(ax)
    axis, (u, v), a, _ = _geometry(frame)
    x0 = frame["reference_position"]
    order = np.argsort(frame["position"][:, axis])  # lowest first: the top face is drawn over what lies beneath
    _nodes(ax, frame, order, u, v, (x0[:, v].min() - a, x0[:, v].max() + a), cmap, size)
    ax.set_title(f"damage, step {frame['step']} ({1e6 * frame['time']:.1f} us)", fontsize=10)
    return ax


def side_view(frame: dict, ax=None, *, center: float | None = None, slab: float | None = None,
              cmap: str = "viridis", depth: float | None = 3.0):
    """A cross-section through the impact axis: the nodes whose second in-plane coordinate lay within
    ``slab`` (default 1.5 spacings) of ``center`` (default the plate's middle), at their current positions,
    coloured by damage; the view reaches ``depth`` plate thicknesses below the plate (debris further
    down is cut off; None: down to the lowest node of the section)."""
    ax = _axes(ax)
    axis, (u, v), a, thick = _geometry(frame)
    x0 = frame["reference_position"]
    c = 0.5 * (x0[:, v].min() + x0[:, v].max()) if center is None else center
    half = 1.5 * a if slab is None else slab
    sel = np.flatnonzero(np.abs(x0[:, v] - c) <= half)
    bottom = (frame["position"][sel, axis].min() - a if depth is None else x0[:, axis].min() - depth * thick)
    _nodes(ax, frame, sel, u, axis, (min(bottom, x0[:, axis].min() - a), x0[:, axis].max() + thick), cmap, None)
    ax.set_title(f"section |{AXES[v]} - {1e3 * c:.2f} mm| <= {1e3 * half:.2f} mm", fontsize=10)
    return ax


def view3d(frame: dict, ax=None, *, cmap: str = "viridis", depth: float | None = 3.0, size: float = 2.0,
           elev: float = 20.0, azim: float = 60.0, cut: bool = True):
    """The body in 3D at its current positions, coloured by damage, the impact axis up (a matplotlib 3D
    scatter, so it renders headless too). ``cut`` leaves out the nodes of the near half (in front of
    the plane through the plate's middle), showing the crater in section; ``depth`` as in `side_view`.
    ``ax`` must be a 3D Axes (``projection="3d"``); None makes one."""
    if ax is None:
        import matplotlib.pyplot as plt

        ax = plt.figure(figsize=(6.0, 5.0)).add_subplot(projection="3d")
    elif getattr(ax, "name", "") != "3d":
        raise ValueError("view3d needs a 3D Axes: make it with fig.add_subplot(projection='3d')")
    axis, (u, v), a, thick = _geometry(frame)
    x, x0 = frame["position"], frame["reference_position"]
    keep = np.ones(len(x), bool)
    if cut:
        keep &= x0[:, v] <= 0.5 * (x0[:, v].min() + x0[:, v].max()) + 0.5 * a
    lo = x[keep, axis].min() - a if depth is None else x0[:, axis].min() - depth * thick
    keep &= (x[:, axis] >= lo) & (x[:, axis] <= x0[:, axis].max() + thick)
    for d in (u, v):  # the plate's footprint: debris thrown sideways beyond it is left out
        keep &= (x[:, d] >= x0[:, d].min() - a) & (x[:, d] <= x0[:, d].max() + a)
    idx = np.flatnonzero(keep)
    sc = ax.scatter(x[idx, u] * 1e3, x[idx, v] * 1e3, x[idx, axis] * 1e3, c=frame["damage"][idx], s=size,
                    cmap=cmap, vmin=0.0, vmax=1.0, linewidths=0, depthshade=False, rasterized=True)
    spans = [np.ptp(x0[:, d]) + 2 * a for d in (u, v)] + [max(x0[:, axis].max() + thick - lo, a)]
    ax.set_box_aspect(spans, zoom=1.1)
    ax.set_xlabel(f"{AXES[u]} (mm)")
    ax.set_ylabel(f"{AXES[v]} (mm)")
    ax.set_zlabel(f"{AXES[axis]} (mm)")
    ax.view_init(elev=elev, azim=azim)
    ax.figure.colorbar(sc, ax=ax, label="damage", shrink=0.6, pad=0.15)
    ax.set_title(f"step {frame['step']} ({1e6 * frame['time']:.1f} us)", fontsize=10)
    return ax


def series(path: str | Path, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(step, time, value) of observable ``name`` in an output file; a vector observable (the indenter
    force) as its component along the impact axis.  Works on a run in progress.  ValueError, one line,
    for a file that is damaged or holds no such series."""
    import h5py

    from pdjax.output.h5md import open_file, parameters, particles_group, reading, series_problem

    with open_file(path) as f, reading(path):
        particles_group(f, path)  # a ValueError for an HDF5 file pdjax did not write
        obs = f["observables"] if "observables" in f else None
        names = sorted(obs) if isinstance(obs, h5py.Group) else []
        if name not in names:
            raise ValueError(f"{path}: no observable {name!r}; it has {', '.join(names) or 'none'}")
        g = obs[name]
        why = series_problem(g)
        if why is not None:
            raise ValueError(f"{path}: observables/{name} {why}: it is not a whole pdjax output file; rerun its scene")
        n = min(g[k].shape[0] for k in ("step", "time", "value"))  # a frame being written is not complete
        value = g["value"][:n]
        if value.ndim == 2:
            value = value[:, parameters(f, path, (), check=("axis",)).get("axis", 1)]
        return g["step"][:n], g["time"][:n], value


def trace(path: str | Path, name: str = "pressure", ax=None, *, against: str = "step", label: str | None = None,
          **style: Any):
    """Observable ``name`` of an output file against ``against`` ('step' or 'time', in us); several calls
    on one Axes overlay runs (pass ``label``)."""
    if against not in ("step", "time"):
        raise ValueError(f"against = {against!r}: must be 'step' or 'time'")
    ax = _axes(ax)
    step, t, value = series(path, name)
    ax.plot(step if against == "step" else 1e6 * t, value, label=label, **style)
    ax.set_xlabel("step" if against == "step" else "time (us)")
    ax.set_ylabel(name.replace("_", " "))
    if label is not None:
        ax.legend(fontsize=8)
    return ax


def sweep(x, ys: dict[str, Any], ax=None, *, xlabel: str = "", ylabel: str = "", **style: Any):
    """Lines of a parameter sweep: ``ys`` maps a label to the values at ``x`` (e.g. radius against speed
    for each alpha)."""
    ax = _axes(ax)
    for label, y in ys.items():
        ax.plot(x, y, marker="o", label=label, **style)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if ys:
        ax.legend(fontsize=8)
    return ax


def frame_figure(path: str | Path, frame: int = -1):
    """The damage map and the cross-section of one frame side by side, titled with its metrics
    (`pdjax.metrics.NonFinite` for a frame whose positions or damage are not finite)."""
    import matplotlib.pyplot as plt

    from pdjax import metrics
    from pdjax.output.h5md import read_frame

    fr = read_frame(path, frame)
    m = metrics.of_frame(fr)  # first: nothing is drawn of a frame without numbers
    fig, (left, right) = plt.subplots(1, 2, figsize=(11.0, 4.8))
    damage_map(fr, left)
    side_view(fr, right)
    fig.suptitle(f"{Path(path).name}, frame {fr['index']} (of 0-{fr['frames'] - 1}): "
                 f"perforation radius {1e3 * m['perforation_radius']:.3f} mm, ejected "
                 f"{100 * m['ejected_fraction']:.2f} %, mean damage {m['mean_damage']:.3f}", fontsize=10)
    fig.tight_layout()
    return fig
