"""The pdjax-vs-LAMMPS validation tables: the rows of one study (:func:`rows`, :class:`Row`), the report's
tables built from them (:func:`main_rows`, :func:`early_rows`, :func:`thermo_rows`, columns
:data:`HEADER`) and their rendering as markdown (:func:`md_table`) or plain text (:func:`text_table`).
The runs and comparisons they show come from :mod:`pdjax.validation.compare`; ``pdjax.validation.report``
prints and writes them."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Optional

import numpy as np

from pdjax.validation.compare import (
    HIST_BINS,
    Study,
    align,
    same_first_break,
    steps_until_break,
)
from pdjax.validation.tolerances import EARLY_BOUND, tolerance

__all__ = ["HEADER", "Row", "early_rows", "main_rows", "md_table", "rows", "text_table", "thermo_rows"]


@dataclass(frozen=True)
class Row:
    """One line of the validation table.  ``passed`` is None for information-only rows."""

    scene: str
    quantity: str
    pdjax: str
    lammps: str
    difference: str
    spread_threads: str
    spread_jitter: str
    tolerance: str
    passed: Optional[bool]
    note: str = ""


def _g(x: float, digits: int = 3) -> str:
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if x == 0:
        return "0"
    return f"{x:.{digits}g}" if 1e-3 <= abs(x) < 1e5 else f"{x:.{digits - 1}e}"


def rows(st: Study, label: str = "pdjax") -> list[Row]:
    """The table rows of one study for the pdjax run ``label``."""
    t, d = st.candidates[label]
    lmp, name, n = st.lammps, st.spec.name, st.n_nodes
    sp = st.spread
    out: list[Row] = []
    row = lambda *a, **k: out.append(Row(name, *a, **k))  # noqa: E731

    # counts
    row("nodes", str(t.n_nodes), str(lmp.n_nodes), str(t.n_nodes - lmp.n_nodes), "", "", "equal",
        t.n_nodes == lmp.n_nodes)
    lb = align(t, lmp).bond_count
    row("bond ends", str(int(t.bond_count.sum())), str(int(lb.sum())), str(int(t.bond_count.sum() - lb.sum())),
        "", "", "equal", int(t.bond_count.sum()) == int(lb.sum()))
    bad = int(np.sum(t.bond_count != lb))
    row("nodes with another bond count", "", "", str(bad), "", "", "0", bad == 0)

    # before the first break
    early = [s for s in steps_until_break(lmp) if s in d.fields]
    if early:
        su = max(early, key=lambda s: d.fields[s][0])
        sv = max(early, key=lambda s: d.fields[s][1])
        for what, s, i in (("u", su, 0), ("v", sv, 1)):
            ok = [x for x in early if d.fields[x][i] <= EARLY_BOUND]
            row(f"rel. {what} difference, steps {early[0]}..{early[-1]} (worst step {s})", "", "",
                _g(d.fields[s][i]), _g(sp["threads"].fields[s][i]), _g(sp["jitter"].fields[s][i]),
                _g(EARLY_BOUND), d.fields[s][i] <= EARLY_BOUND,
                note=f"<= 1e-8 at {len(ok)} of {len(early)} steps")
    pb, lb_ = st.pdjax_break[label], st.lammps_break
    row("first break: step", str(pb.step), str(lb_.step), str(pb.step - lb_.step), "", "", "equal",
        pb.step == lb_.step)
    same = same_first_break(pb, lb_)
    row("first break: damaged nodes (same nodes, damage to 1e-12)", str(len(pb.keys)), str(len(lb_.keys)),
        "same" if same else "differ", "", "", "same", same)

    # thermo at every thermo step
    thermo_steps = sorted(d.thermo["ke"])
    for key, label_q, series_a, series_b in (
            ("ke", "thermo ke", t.ke, lmp.ke), ("press_v", "thermo press x box volume", t.press * t.volume,
                                                 lmp.press * lmp.volume)):
        ratios = {s: d.thermo[key][s] / st.thermo_tolerance(key, s) for s in thermo_steps}
        s = max(ratios, key=ratios.get)
        fails = [x for x in thermo_steps if ratios[x] > 1]
        row(f"{label_q}, worst of steps {thermo_steps[0]}..{thermo_steps[-1]} (step {s})",
            _g(series_a[t.at(s)], 6), _g(series_b[lmp.at(s)], 6), _g(d.thermo[key][s]),
            _g(sp["threads"].thermo[key][s]), _g(sp["jitter"].thermo[key][s]), _g(st.thermo_tolerance(key, s)),
            not fails, note=("fails at steps " + ", ".join(map(str, fails))) if fails else "all steps pass")
    s = thermo_steps[-1]
    row(f"thermo press (raw, own box), step {s}", _g(t.press[-1], 6), _g(lmp.press[-1], 6),
        _g(d.thermo["press"][s]), _g(sp["threads"].thermo["press"][s]), _g(sp["jitter"].thermo["press"][s]), "",
        None, note="differs by the box: LAMMPS keeps the box of its last re-neighbouring")
    row(f"box volume, step {s}", _g(t.volume[-1], 6), _g(lmp.volume[-1], 6), _g(d.thermo["volume"][s]),
        _g(sp["threads"].thermo["volume"][s]), _g(sp["jitter"].thermo["volume"][s]), "", None)

    # final state
    tol = tolerance("hist", st.spread_of(lambda x: x.hist), n_nodes=n)
    row(f"damage histogram ({HIST_BINS} bins) L1/N, step {s}", " ".join(map(str, d.hist_a)),
        " ".join(map(str, d.hist_b)), _g(d.hist), _g(sp["threads"].hist), _g(sp["jitter"].hist), _g(tol),
        d.hist <= tol)
    row(f"nodes whose damage differs (> 1e-9), step {s}", "", "", str(d.damage_nodes),
        str(sp["threads"].damage_nodes), str(sp["jitter"].damage_nodes), "", None)
    r_l = d.metrics_b["perforation_radius"]
    tol = tolerance("perforation_radius", st.spread_of(lambda x: x.perforation_radius), n_nodes=n,
                    spacing=lmp.spacing, radius=r_l)
    row(f"perforation radius (mm), step {s}", _g(1e3 * d.metrics_a["perforation_radius"], 4), _g(1e3 * r_l, 4),
        _g(1e3 * d.perforation_radius), _g(1e3 * sp["threads"].perforation_radius),
        _g(1e3 * sp["jitter"].perforation_radius), _g(1e3 * tol), d.perforation_radius <= tol)
    tol = tolerance("ejected_fraction", st.spread_of(lambda x: x.ejected_fraction), n_nodes=n)
    row(f"ejected fraction, step {s}", _g(d.metrics_a["ejected_fraction"], 4), _g(d.metrics_b["ejected_fraction"], 4),
        _g(d.ejected_fraction), _g(sp["threads"].ejected_fraction), _g(sp["jitter"].ejected_fraction), _g(tol),
        d.ejected_fraction <= tol)
    row(f"rel. u / v difference, step {s}", "", "", f"{_g(d.final_u)} / {_g(d.final_v)}",
        f"{_g(sp['threads'].final_u)} / {_g(sp['threads'].final_v)}",
        f"{_g(sp['jitter'].final_u)} / {_g(sp['jitter'].final_v)}", "", None)
    return out


HEADER = ("scene", "quantity", "pdjax", "LAMMPS", "pdjax - LAMMPS", "spread: 1 vs 2 threads",
          "spread: 1e-18 m jitter", "tolerance", "pass")


def _verdict(p: bool | None) -> str:
    return "info" if p is None else ("pass" if p else "FAIL")


def md_table(header: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    esc = lambda s: str(s).replace("|", "\\|")  # noqa: E731
    lines = ["| " + " | ".join(map(esc, header)) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(map(esc, r)) + " |" for r in body]
    return "\n".join(lines)


def text_table(header: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    cols = list(zip(*([list(header)] + [list(map(str, r)) for r in body])))
    w = [max(len(c) for c in col) for col in cols]
    fmt = lambda r: "  ".join(str(x).ljust(n) for x, n in zip(r, w))  # noqa: E731
    return "\n".join([fmt(header), fmt(["-" * n for n in w])] + [fmt(r) for r in body])


def main_rows(studies: Sequence[Study], label: str = "pdjax",
              pending: Sequence[tuple[str, str]] = ()) -> list[list[str]]:
    """The rows of :data:`HEADER` for every study (:func:`rows`), then one "pending" row per (name, why) of
    ``pending``."""
    out = []
    for st in studies:
        for r in rows(st, label):
            q = r.quantity + (f" [{r.note}]" if r.note else "")
            out.append([r.scene, q, r.pdjax, r.lammps, r.difference, r.spread_threads, r.spread_jitter, r.tolerance,
                        _verdict(r.passed)])
    for name, why in pending:
        out.append([name, why, "", "", "", "", "", "", "pending"])
    return out


def early_rows(st: Study) -> list[list[str]]:
    """Relative u, v differences at every sample before the first break, for each pdjax variant."""
    out = []
    for s in steps_until_break(st.lammps):
        line = [st.spec.name, str(s)]
        for label, (_, d) in st.candidates.items():
            du, dv = d.fields[s]
            line += [f"{du:.2e}", f"{dv:.2e}", "pass" if max(du, dv) <= EARLY_BOUND else "FAIL"]
        line += [f"{st.spread['jitter'].fields[s][0]:.1e} / {st.spread['jitter'].fields[s][1]:.1e}"]
        out.append(line)
    return out


def thermo_rows(st: Study, label: str = "pdjax") -> list[list[str]]:
    """ke and press*V at every thermo step: difference, both spreads, tolerance, verdict."""
    _, d = st.candidates[label]
    out = []
    for s in sorted(d.thermo["ke"]):
        line = [st.spec.name, str(s)]
        for key in ("ke", "press_v"):
            tol = st.thermo_tolerance(key, s)
            line += [f"{d.thermo[key][s]:.2e}", f"{st.spread['threads'].thermo[key][s]:.1e}",
                     f"{st.spread['jitter'].thermo[key][s]:.1e}", f"{tol:.1e}",
                     "pass" if d.thermo[key][s] <= tol else "FAIL"]
        out.append(line)
    return out
