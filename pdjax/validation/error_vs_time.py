"""Error against run time (issue 13, part 1): how wrong is what a user reads, and what a better answer costs.

The calibration scene (plate-impact at 200 m/s, alpha 0.25, s00 0.00627, float64) is read where the
calibration reads it, at T = `pdjax.forward.hole_steps` x 1e-7 s (31.6 us), by what users read:
perforation radius, ejected fraction, back-face deflection (`pdjax.metrics`), the peak force on the
indenter, and the damage field (L1 distance on a common grid, `damage_grid`).  Each case is a
K-member ensemble of impacts at the sub-lattice offsets of `pdjax.impact_points` (the model's answer,
as in the calibration); its value is the members' mean, its cost the members' stepping time.

Knobs, each alone from the base case (the paper's 0.5 mm lattice at the scene's time step, 1e-7 s =
0.65 of the sharp limit 2/omega_max), and in combination along the two refinement paths:
- lattice spacing at the paper's horizon of 1.5 mm (m = horizon/spacing 3 ... 6): the paper's model;
- lattice spacing at m = 3 (horizon 3a): micromodulus 18K/(pi horizon^4) and s00 scaled as
  horizon^-1/2, which holds the fracture energy G0 = 9/5 K horizon s00^2 of PMB (alpha = 0) fixed;
- time step 0.25 ... 1 of the sharp limit; float32; contact skin; smooth damage width;
- the ensemble size K (the base case has 16 members; a K-member answer is the mean of the first K),
  and the centred impact of the scene as it is.
The reference is the finest lattice this machine affords in minutes at the paper's horizon (0.25 mm,
m = 6, 45225 nodes, 29 M bonds) at half the sharp limit; the m = 3 path is also compared with its own
finest (1/6 mm), since each horizon is another model.  Every time step is T / steps, so all runs end
at T; frames every ~0.4 us give the force history (peak refined by a parabola through the top three).

From the repository's root:

    python -m pdjax.validation.error_vs_time                  # the study, 26 cases, ~85 min here (saves as it goes)
    python -m pdjax.validation.error_vs_time --analyse --plot docs/error_vs_time.png --markdown docs/error_vs_time_table.md
    python -m pdjax.validation.error_vs_time --quick --out /tmp/q.json  # three cases on the 985-node plate (CI)
    python -m pdjax.validation.error_vs_time --deflection-history       # why the deflection at 31.6 us reads 0

Runs are saved after each case to ``--out`` (JSON, the member-mean damage fields beside it as .npz)
and skipped when found there, so an interrupted study goes on where it stopped.  ``--out`` defaults to
the study's record, `OUT` (studies/error-vs-time/error_vs_time.json of the repository pdjax runs from);
pdjax installed on its own has no such folder, and then needs ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

import pdjax
from pdjax import impact_points, metrics
from pdjax.forward import hole_steps
from pdjax.metrics import column_index  # the metrics' own grouping of nodes into lattice columns
from pdjax.scene import micromodulus as pmb_micromodulus
from pdjax.stability import UnstableRunError, step_limits

if TYPE_CHECKING:
    from pdjax.simulation import RunResult

BULK = 69e9  # Pa (paper, Table 1): micromodulus 18 K / (pi horizon^4)
S00, ALPHA, SPEED = 0.00627, 0.25, 200.0
HORIZON = 0.0015  # m, the paper's
FRAME = 4e-7  # s between frames (the force history)
JITTER = 1e-9  # m/s: initial velocities for the round-off floor
REDUCED = ["target.radius=0.004", "clamp.0.radius=0.003"]  # the 985-node plate of the tests
GRID_SIGMA = 5e-4  # m: the common grid's smoothing (the coarsest lattice spacing)
GRID_STEP = 2.5e-4  # m between grid points
#: The study's folder in the repository this module runs from (pdjax installed editable, or run in place).
STUDY = Path(__file__).resolve().parents[2] / "studies" / "error-vs-time"
#: Where the runs are saved by default: the study's record; None where there is no study folder.
OUT: Path | None = STUDY / "error_vs_time.json" if STUDY.is_dir() else None
QUANTITIES = (("perforation_radius", "radius", 1e3, "mm"), ("ejected_fraction", "ejected", 1e2, "%"),
              ("back_face_deflection", "deflection", 1e3, "mm"), ("peak_force", "peak force", 1e-3, "kN"))


def micromodulus(horizon: float, bulk_modulus: float = BULK) -> float:
    """PMB's micromodulus c = 18 K / (pi horizon^4) (N/m^6) of ``horizon`` (m) and the bulk modulus K
    (Pa): the library's (`pdjax.scene.micromodulus`)."""
    return pmb_micromodulus(bulk_modulus, horizon)


def lattice_sets(a: float, horizon: float, s00: float = S00) -> list[str]:
    """Scene overrides for spacing ``a`` and ``horizon`` (padded by 2e-4 a so it catches whole spacings,
    as LAMMPS inputs do), the micromodulus of that horizon and ``s00``."""
    return [f"lattice.spacing={a!r}", f"material.horizon={horizon + 2e-4 * a!r}",
            f"material.micromodulus={micromodulus(horizon)!r}", f"material.s00={s00!r}"]


def fixed_g0_s00(horizon: float) -> float:
    """s00 that keeps PMB's fracture energy G0 = 9/5 K horizon s00^2 at the paper's value."""
    return S00 * math.sqrt(HORIZON / horizon)


def time_grid(t_end: float, sharp: float, factor: float) -> tuple[float, int, int]:
    """(dt, steps, output_every): the largest dt <= factor x sharp with steps x dt = t_end exactly."""
    steps = max(1, math.ceil(t_end / (factor * sharp) - 1e-9))
    dt = t_end / steps
    return dt, steps, max(1, round(FRAME / dt))


def peak(t: np.ndarray, f: np.ndarray) -> float:
    """Largest value of a sampled curve: the vertex of the parabola through the top sample and its
    neighbours (the top sample itself at an end, or where the three are not concave)."""
    i = int(np.argmax(f))
    if i == 0 or i == len(f) - 1:
        return float(f[i])
    (t0, t1, t2), (f0, f1, f2) = t[i - 1:i + 2], f[i - 1:i + 2]
    d01, d12 = (f1 - f0) / (t1 - t0), (f2 - f1) / (t2 - t1)
    curv = (d12 - d01) / (t2 - t0)  # half the second derivative
    if curv >= 0:
        return float(f1)
    tv = 0.5 * (t0 + t1) - d01 / (2 * curv)  # where the parabola's slope is 0
    return float(f0 + d01 * (tv - t0) + curv * (tv - t0) * (tv - t1))


def damage_grid(x0: np.ndarray, damage: np.ndarray, spacing: float, center: np.ndarray, radius: float,
                axis: int = 1, sigma: float = GRID_SIGMA, step: float = GRID_STEP) -> np.ndarray:
    """Damage on a common in-plane grid: each lattice column's mean damage (over the thickness), at its
    initial position relative to the impact point ``center``, smoothed by a Gaussian of width ``sigma``
    (normalised, so lattices of any spacing give the same field for the same damage) at the points of
    a square grid of ``step`` within ``radius`` of the impact point.  L1 distance: the mean |difference|."""
    across = [d for d in range(3) if d != axis]
    col = column_index(x0, spacing, axis)
    n = np.bincount(col)
    d_col = np.bincount(col, weights=damage) / n
    p_col = np.stack([np.bincount(col, weights=x0[:, k]) / n for k in across], axis=1) - np.asarray(center)[across]
    g = np.arange(-radius, radius + 0.5 * step, step)
    gx, gz = np.meshgrid(g, g, indexing="ij")
    inside = gx**2 + gz**2 <= radius**2
    pts = np.stack([gx[inside], gz[inside]], axis=1)
    out = np.empty(len(pts))
    for s in range(0, len(pts), 512):  # [512, columns] at a time
        q = pts[s:s + 512]
        w = np.exp(-((q[:, None, 0] - p_col[None, :, 0]) ** 2 + (q[:, None, 1] - p_col[None, :, 1]) ** 2)
                   / (2 * sigma**2))
        out[s:s + 512] = (w @ d_col) / w.sum(axis=1)
    return out


@dataclasses.dataclass
class Case:
    """One case of the study: the lattice, horizon and s00 it runs, its time step, its ensemble size and
    its other scene overrides (``sets``)."""

    name: str
    group: str
    a: float = 5e-4
    horizon: float = HORIZON
    s00: float = S00
    dt_factor: float | None = None  # of the sharp limit; None: the scene's 1e-7 s (0.65 of it at 0.5 mm)
    members: int = 4
    sets: tuple = ()
    jitter: int = 0  # seed of the initial-velocity jitter (0: none)
    centred: bool = False  # the scene's own centre instead of the offsets
    reference: bool = False


def cases(quick: bool) -> list[Case]:
    """The study's cases, in the table's order; ``quick``: the CI's three on the reduced plate."""
    if quick:  # the CI's: base, one knob, a finer reference, on the reduced plate
        return [Case("base", "base", members=2), Case("dt 0.5", "time step", dt_factor=0.5, members=2),
                Case("a 0.375 m4", "spacing, horizon 1.5 mm", a=3.75e-4, dt_factor=0.5, members=1, reference=True)]
    g_d, g_m = "spacing, horizon 1.5 mm", "spacing, m = 3"
    out = [Case("base", "base", members=16),
           Case("a 0.25 m6", g_d, a=2.5e-4, dt_factor=0.5, members=2, reference=True)]
    out += [Case("centred", "ensemble", members=1, centred=True),
            Case("jitter 1", "round-off", members=1, jitter=1), Case("jitter 2", "round-off", members=1, jitter=2)]
    out += [Case(f"dt {f:g}", "time step", dt_factor=f) for f in (0.25, 0.5, 0.8, 0.95, 1.0)]
    out += [Case("float32", "precision", sets=("run.dtype=float32",))]
    out += [Case(f"skin {s:g}", "contact skin", sets=(f"contact.skin={s!r}",)) for s in (0.25, 1.0, 2.0)]
    out += [Case(f"smooth {w:g}", "smooth width", sets=("damage.model=smooth", f"damage.width={w!r}"))
            for w in (0.3, 0.1, 0.03, 0.01)]
    for a, k in ((3.75e-4, 4), (3e-4, 4)):
        out.append(Case(f"a {1e3 * a:g} m{round(HORIZON / a)}", g_d, a=a, members=k))
    for a, k in ((3.75e-4, 4), (3e-4, 4), (2.5e-4, 4), (2e-4, 2), (5e-4 / 3, 2)):
        h = 3 * a
        out.append(Case(f"a {1e3 * a:.3g} h {1e3 * h:.3g}", g_m, a=a, horizon=h, s00=fixed_g0_s00(h), members=k))
    out.append(Case("a 0.25 h 0.75 f32", "precision", a=2.5e-4, horizon=7.5e-4, s00=fixed_g0_s00(7.5e-4),
                    sets=("run.dtype=float32",)))
    return out


def base_sets(plate: list[str]) -> list[str]:
    """The calibration scene's overrides of plate-impact (alpha, speed) on the plate ``plate`` gives."""
    return plate + [f"material.alpha={ALPHA!r}", f"indenter.velocity=[0,{-SPEED!r},0]"]


def run_case(case: Case, plate: list[str], t_end: float,
             log: Callable[[str], object] = print) -> tuple[dict, list[np.ndarray]]:
    """Every member of ``case``: what it reads at t_end and what it cost; each member's damage grid."""
    sets = base_sets(plate) + lattice_sets(case.a, case.horizon, case.s00) + list(case.sets)
    t0 = time.perf_counter()
    probe = pdjax.setup(pdjax.load_scene("plate-impact", sets))
    sharp = step_limits(probe.model, probe.params, False).sharp
    factor = case.dt_factor if case.dt_factor is not None else 1e-7 / sharp_of(plate)
    dt, steps, every = time_grid(t_end, sharp, factor)
    sets += [f"run.dt={dt!r}", f"run.steps={steps}", f"run.output_every={every}"]
    scene = pdjax.load_scene("plate-impact", sets)
    ax = scene.impact_axis
    centers = ([np.asarray(scene.indenter.center, float)] if case.centred else
               impact_points.centers(scene.indenter.center, case.a, ax, case.members))
    radius = min(c.radius for c in scene.clamps) - GRID_SIGMA  # the free plate, less one smoothing width
    row = {**dataclasses.asdict(case), "sets": list(case.sets), "dt": dt, "steps": steps, "output_every": every,
           "sharp": sharp, "nodes": probe.n_nodes, "bonds": probe.n_bond_ends // 2, "members_run": []}
    del probe
    fields = []
    for i, c in enumerate(centers):
        ts = time.perf_counter()
        sim = pdjax.setup(pdjax.load_scene("plate-impact", sets + [f"indenter.center={list(map(float, c))}"]))
        if case.jitter:
            v0 = np.random.default_rng(case.jitter).normal(0.0, JITTER, sim.reference_positions.shape)
            v0[sim.clamped] = 0.0
            sim = dataclasses.replace(sim, v0=v0)
        setup_s = time.perf_counter() - ts
        m = {"center": [float(v) for v in c], "setup_s": setup_s}
        history: list[tuple[float, float]] = []  # (time, |force on the indenter|) at every frame
        try:
            res = pdjax.run(sim, progress=False, log=None,
                            on_frame=lambda _s, t, o: history.append((t, float(np.linalg.norm(o["indenter_force"])))))
        except UnstableRunError as e:
            m.update(status="stopped", message=str(e).splitlines()[0])
            row["members_run"].append(m)
            log(f"  {case.name} member {i}: stopped: {m['message']}")
            break
        t, force = np.array(history).T
        met = res.metrics
        m.update(status="ok", step_s=res.step_s, wall_s=res.wall_s, compile_s=res.compile_s,
                 contact_builds=res.contact_builds, peak_force=peak(t, force), **met)
        fields.append(damage_grid(sim.reference_positions, _damage(res), case.a, c, radius, ax))
        row["members_run"].append(m)
        log(f"  {case.name} member {i}: r {1e3 * met['perforation_radius']:.4f} mm, peak {m['peak_force']:.1f} N, "
            f"{1e3 * res.step_s / steps:.2f} ms/step, {res.wall_s:.1f} s")
    row["seconds"] = time.perf_counter() - t0
    return row, fields


def _damage(res: RunResult) -> np.ndarray:
    return np.asarray(res.observables["damage"], np.float64)


_SHARP: dict[tuple[str, ...], float] = {}


def sharp_of(plate: list[str]) -> float:
    """The sharp limit of the base case (the paper's lattice): the scene's 1e-7 s is a fraction of it."""
    key = tuple(plate)
    if key not in _SHARP:
        sim = pdjax.setup(pdjax.load_scene("plate-impact", base_sets(plate) + lattice_sets(5e-4, HORIZON)))
        _SHARP[key] = step_limits(sim.model, sim.params, False).sharp
    return _SHARP[key]


def calibration_time(plate: list[str]) -> float:
    """Where the calibration reads the hole: hole_steps at 200 m/s, times the scene's 1e-7 s."""
    scene = pdjax.load_scene("plate-impact", base_sets(plate))
    return hole_steps(scene) * scene.run.dt


def answers(rows: list[dict], fields: dict) -> list[dict]:
    """One answer per case (and per ensemble size K of the base case): the members' mean of every
    quantity, its standard error over the members, the stepping time of all members, the mean field."""
    out = []
    for r in rows:
        ok = [m for m in r["members_run"] if m["status"] == "ok"]
        subsets = [(r["name"], r["group"], len(ok))]
        if r["name"] == "base":  # the ensemble sizes: the first K of its members
            subsets += [(f"K {k}", "ensemble", k) for k in (1, 2, 4, 8) if k < len(ok)]
        stopped = len(ok) < len(r["members_run"])  # a member was stopped by the guard
        for name, group, k in subsets:
            if k == 0 or (stopped and name == r["name"]):
                out.append({"name": name, "group": group, "row": r, "status": "stopped", "K": k})
                continue
            ms = ok[:k]
            a = {"name": name, "group": group, "row": r, "status": "ok", "K": k,
                 "cost_s": sum(m["step_s"] for m in ms), "wall_s": sum(m["wall_s"] for m in ms),
                 "ms_per_step": 1e3 * np.mean([m["step_s"] for m in ms]) / r["steps"]}
            for q, *_ in QUANTITIES:
                v = np.array([m[q] for m in ms])
                a[q] = float(v.mean())
                a[q + "_sd"] = float(v.std(ddof=1)) if k > 1 else float("nan")  # one member's scatter
            if r["name"] == "base" and f"base/{k - 1}" in fields:
                a["field"] = np.mean([fields[f"base/{i}"] for i in range(k)], axis=0)
            else:
                a["field"] = fields.get(r["name"])
            out.append(a)
    return out


def errors(ans: list[dict], ref: dict) -> None:
    """Each answer's distance from ``ref``, in place: |difference| per quantity, its noise (the two
    standard errors combined, each the member scatter over sqrt K; with fewer than 4 members, the base
    case's 16-member scatter), and the L1 distance of the mean damage fields."""
    base = next(a for a in ans if a["name"] == "base")
    sd = lambda a, q: a[q + "_sd"] if a["K"] >= 4 else base[q + "_sd"]  # noqa: E731
    for a in ans:
        if a["status"] != "ok":
            continue
        for q, *_ in QUANTITIES:
            a[q + "_err"] = abs(a[q] - ref[q])
            a[q + "_noise"] = 0.0 if a is ref else math.hypot(sd(a, q) / math.sqrt(a["K"]),
                                                               sd(ref, q) / math.sqrt(ref["K"]))
        f, g = a.get("field"), ref.get("field")
        a["damage_l1"] = float(np.mean(np.abs(f - g))) if f is not None and g is not None and len(f) == len(g) \
            else float("nan")


def _largest(ans: list[dict], q: str) -> float:
    return max((abs(a[q]) for a in ans if a["status"] == "ok"), default=0.0)


def shown_quantities(ans: list[dict]) -> list[tuple]:
    """The quantities some answer gives as more than 0.000 in the table's units (the back-face deflection
    at 31.6 us does not: the plate left around the hole has sprung back above its initial plane, so
    the metric reads the clamped ring's 0)."""
    return [qq for qq in QUANTITIES if qq[2] * _largest(ans, qq[0]) >= 5e-4]


def hidden_note(ans: list[dict]) -> str:
    """A line for each quantity the table leaves out (`shown_quantities`), with its largest value."""
    hidden = [qq for qq in QUANTITIES if qq not in shown_quantities(ans)]
    return "".join(f"\n\nNot shown: {label}, at most {scale * _largest(ans, q):.2g} {unit} in every answer."
                   for q, label, scale, unit in hidden)


def table(ans: list[dict], ref: dict, path_ref: dict | None) -> str:
    """The markdown table of every answer: its case, cost, values and errors against ``ref`` (the
    reference is marked, and so is ``path_ref``, the m = 3 path's finest lattice)."""
    qs = shown_quantities(ans)
    hdr = ("| case | group | nodes | bonds | dt / sharp | steps | K | ms/step | stepping s | "
           + " | ".join(f"{label} {unit} | err" for _, label, _, unit in qs) + " | damage L1 |")
    lines = [hdr, "|" + "---|" * (hdr.count("|") - 1)]
    for a in ans:
        r = a["row"]
        head = (f"| {a['name']}{' (reference)' if a is ref else ''}{' (m = 3 finest)' if a is path_ref else ''} | "
                f"{a['group']} | {r['nodes']} | {r['bonds']} | {r['dt'] / r['sharp']:.3f} | {r['steps']} | {a['K']} |")
        if a["status"] != "ok":
            lines.append(head + " stopped by the guard |" + " |" * (2 * len(qs) + 2))
            continue
        cells = [f"{a['ms_per_step']:.1f}", f"{a['cost_s']:.1f}"]
        for q, _, scale, _unit in qs:
            cells.append(f"{scale * a[q]:.3f}")
            cells.append(f"{scale * a[q + '_err']:.3f} ± {scale * a[q + '_noise']:.3f}" if a is not ref else "0")
        cells.append(f"{a['damage_l1']:.4f}")
        lines.append(head + " " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pareto(points: list[tuple[float, float]]) -> list[bool]:
    """Which (cost, error) points no other point beats in both."""
    return [not any((c2 <= c and e2 <= e) and (c2 < c or e2 < e) for c2, e2 in points) for c, e in points]


def plot(ans: list[dict], ref: dict, path: Path) -> None:
    """Error against stepping time, one panel per quantity, for the answers of the reference's model
    (the paper's horizon); the m = 3 path is another model at each horizon and has its own table."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [a for a in ans if a["status"] == "ok" and a is not ref and a["row"]["horizon"] == ref["row"]["horizon"]]
    groups = list(dict.fromkeys(a["group"] for a in shown))
    colours = dict(zip(groups, plt.cm.tab10.colors))
    base = next(a for a in shown if a["name"] == "base")
    panels = [qq for qq in QUANTITIES if qq[2] * abs(base[qq[0]]) >= 5e-4] + [("damage_l1", "damage L1", 1.0, "")]
    fig, axes = plt.subplots(2, (len(panels) + 1) // 2, figsize=(9.5, 8.5))
    for ax, (q, label, scale, unit) in zip(axes.flat, panels):
        key = q if q == "damage_l1" else q + "_err"
        pts = [(a["cost_s"], scale * a[key]) for a in shown]
        floor = 1e-3 * max(e for _, e in pts)  # an error of 0 is drawn here
        front = pareto(pts)
        for a, (c, e), on in zip(shown, pts, front):
            ax.scatter(c, max(e, floor), color=colours[a["group"]], edgecolor="k" if on else "none",
                       s=46 if on else 24, zorder=3, label=a["group"])
            if on or a["name"] in ("base", "centred"):
                ax.annotate(a["name"], (c, max(e, floor)), fontsize=7, xytext=(3, 3), textcoords="offset points")
        if q != "damage_l1":  # what the base case and the reference differ by from their scatter alone
            ax.axhline(scale * base[q + "_noise"], color="0.5", ls=":", lw=1)
        fr = sorted(p for p, on in zip(pts, front) if on)
        ax.plot([c for c, _ in fr], [max(e, floor) for _, e in fr], color="0.3", lw=0.8, zorder=2)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("stepping time of the answer, all members (s)")
        ax.set_ylabel(f"|{label} - reference| {unit}".strip() if q != "damage_l1" else "L1 distance from the reference")
        ax.set_title(label, fontsize=10)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    fig.legend(uniq.values(), uniq.keys(), loc="lower center", ncol=4, fontsize=8)
    r = ref["row"]
    fig.suptitle(f"plate-impact, {SPEED:g} m/s, alpha {ALPHA:g}, read at {1e6 * r['steps'] * r['dt']:.1f} us, 2-core CPU, "
                 f"float64 unless marked\nerror against the reference ({ref['name']}: {r['nodes']} nodes, "
                 f"K = {ref['K']}); circled: the Pareto front; dotted: the base case's noise", fontsize=9)
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    fig.savefig(path, dpi=110)


def load(out: Path) -> tuple[list[dict], dict]:
    """The saved runs of ``out`` (its rows) and the damage fields beside it; none when not there yet."""
    rows = json.loads(out.read_text())["rows"] if out.exists() else []
    npz = out.with_suffix(".npz")
    fields = dict(np.load(npz)) if npz.exists() else {}
    return rows, fields


def save(out: Path, rows: list[dict], fields: dict, meta: dict) -> None:
    """Write the runs to ``out`` (JSON, ``meta`` and ``rows``) and the damage fields beside it (.npz, float32)."""
    out.write_text(json.dumps({**meta, "rows": rows}, indent=1))
    np.savez_compressed(out.with_suffix(".npz"), **{k: np.asarray(v, np.float32) for k, v in fields.items()})


def analyse(rows: list[dict], fields: dict) -> tuple[list[dict], dict, dict | None, str]:
    """(answers with their errors, the reference, the m = 3 path's finest, the tables as markdown) of
    the saved runs."""
    ans = answers(rows, fields)
    ref = next(a for a in ans if a["row"]["reference"] and a["name"] == a["row"]["name"])
    errors(ans, ref)
    m3 = [a for a in ans if a["group"] == "spacing, m = 3" and a["status"] == "ok"]
    path_ref = min(m3, key=lambda a: a["row"]["a"]) if m3 else None
    text = table(ans, ref, path_ref) + hidden_note(ans)
    if path_ref is not None:
        text += "\n\nThe m = 3 path against its own finest lattice (a %.3g mm, horizon %.3g mm):\n\n" % (
            1e3 * path_ref["row"]["a"], 1e3 * path_ref["row"]["horizon"])
        qs = shown_quantities(ans)
        text += "| case | s00 | " + " | ".join(f"{lab} {u}" for _, lab, _, u in qs) + " | damage L1 |\n"
        text += "|---|---|" + "---|" * (len(qs) + 1) + "\n"
        for a in [b for b in ans if b["row"]["a"] == 5e-4 and b["name"] == "base"] + m3:
            cells = [f"{s * a[q]:.3f} ({s * (a[q] - path_ref[q]):+.3f})" for q, _, s, _ in qs]
            l1 = float(np.mean(np.abs(a["field"] - path_ref["field"])))
            text += f"| {a['name']} | {a['row']['s00']:.5f} | " + " | ".join(cells) + f" | {l1:.4f} |\n"
    return ans, ref, path_ref, text


def deflection_history(plate: list[str], t_end: float) -> None:
    """The base case's first member with frames every 4 steps written to a file: its back-face deflection
    at every frame (the metric reads it at t_end only), and its stepping time with frames every 4 and
    every 100 steps (what the study's frames cost), twice each."""
    import h5py


    sets = base_sets(plate) + lattice_sets(5e-4, HORIZON) + ["run.dt=1e-07", f"run.steps={round(t_end / 1e-7)}"]
    c = impact_points.centers(pdjax.load_scene("plate-impact", sets).indenter.center, 5e-4, 1, 1)[0]
    sets.append(f"indenter.center={list(map(float, c))}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "member.h5"
        for every in (4, 100, 4, 100):
            sim = pdjax.setup(pdjax.load_scene("plate-impact", sets + [f"run.output_every={every}"]))
            res = pdjax.run(sim, output=path if every == 4 else None, progress=False, log=None)
            print(f"frames every {every:3d} steps: {res.ms_per_step:.2f} ms/step stepping, "
                  f"radius {1e3 * res.metrics['perforation_radius']:.4f} mm")
        with h5py.File(path, "r") as f:
            t = f["particles/target/position/time"][()]
            x, d = f["particles/target/position/value"], f["particles/target/damage/value"]
            defl = np.array([metrics.back_face_deflection(sim.reference_positions, x[k], d[k], 5e-4, sim.scene.thickness)
                             for k in range(len(t))])
    k = int(np.argmax(defl))
    print(f"back-face deflection: largest {1e3 * defl[k]:.4f} mm at {1e6 * t[k]:.1f} us, "
          f"{1e3 * defl[-1]:.4f} mm at {1e6 * t[-1]:.1f} us")
    for i in range(0, len(t), 8):
        print(f"  {1e6 * t[i]:5.1f} us  {1e3 * defl[i]:.4f} mm")


def run_study(out: Path, quick: bool, only: Sequence[str] | None, rows: list[dict], fields: dict) -> None:
    """Run every case of `cases` not in ``rows`` yet (only those named in ``only``, when given), adding
    each to ``rows`` and ``fields`` and saving them to ``out`` after it."""
    plate = REDUCED if quick else []
    t_end = calibration_time(plate)
    meta = {"plate": "reduced" if quick else "full", "t_end": t_end, "speed": SPEED, "alpha": ALPHA,
            "dtype": "float64 unless the case sets run.dtype"}
    print(f"plate-impact{' (reduced)' if quick else ''}, {SPEED:g} m/s, alpha {ALPHA:g}: read at "
          f"{1e6 * t_end:.2f} us; base sharp limit {sharp_of(plate):.4g} s", flush=True)
    done = {r["name"] for r in rows}
    for case in cases(quick):
        if case.name in done or (only and case.name not in only):
            continue
        print(f"{case.name} ({case.group}): {case.members} member(s)", flush=True)
        row, fs = run_case(case, plate, t_end)
        rows.append(row)
        if fs:
            fields[case.name] = np.mean(fs, axis=0)
            if case.name == "base":
                fields.update({f"base/{i}": f for i, f in enumerate(fs)})
        save(out, rows, fields, meta)
        pdjax.clear_caches()  # many distinct programs in one process: see pdjax.clear_caches


def parser() -> argparse.ArgumentParser:
    """The command line of ``python -m pdjax.validation.error_vs_time``."""
    ap = argparse.ArgumentParser(prog="python -m pdjax.validation.error_vs_time", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT,
                    help="the saved runs (JSON; damage fields beside it as .npz); default: "
                    + (str(OUT).replace("%", "%%") if OUT else "none, give one"))
    ap.add_argument("--quick", action="store_true", help="three cases on the 985-node plate (the CI's)")
    ap.add_argument("--only", nargs="+", help="run only these cases (names as in the table)")
    ap.add_argument("--analyse", action="store_true", help="only the table and plot, from the saved runs")
    ap.add_argument("--plot", type=Path)
    ap.add_argument("--markdown", type=Path, help="write the table here too")
    ap.add_argument("--deflection-history", action="store_true",
                    help="only the base case's first member: its back-face deflection at every frame")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Run the study (or, with ``--analyse``, only read it), print its tables and write what was asked."""
    ap = parser()
    args = ap.parse_args(argv)
    names = [c.name for c in cases(args.quick)]
    unknown = [n for n in args.only or () if n not in names]
    if unknown:  # a typo would otherwise run nothing and say only that there is nothing to compare
        ap.error(f"--only {unknown[0]!r}: no such case; the cases are: {', '.join(names)}")
    pdjax.enable_x64()  # float64 runs need 64-bit JAX, which importing pdjax leaves off
    plate = REDUCED if args.quick else []
    if args.deflection_history:
        deflection_history(plate, calibration_time(plate))
        return 0
    if args.out is None:
        ap.error("--out: this pdjax has no study folder studies/error-vs-time beside it; give the file that "
                 "holds the runs")
    rows, fields = load(args.out)
    if not args.analyse:
        run_study(args.out, args.quick, args.only, rows, fields)
    order = {c.name: i for i, c in enumerate(cases(args.quick))}
    rows.sort(key=lambda r: order.get(r["name"], len(order)))  # a case run again (--only) keeps its place
    if not any(r["reference"] for r in rows) or not any(r["name"] == "base" for r in rows):
        print("no reference or base case yet: nothing to compare")
        return 0
    ans, ref, _, text = analyse(rows, fields)
    print(text)
    if args.markdown:
        args.markdown.write_text(text + "\n")
    if args.plot:
        plot(ans, ref, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
