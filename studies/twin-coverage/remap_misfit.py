"""The saved maps of the twins the chi^2 test rejects, read again with the misfit scale (no runs).

    python studies/twin-coverage/remap_misfit.py studies/twin-coverage/twin_coverage_reduced.json \\
        studies/twin-coverage/twin_coverage_centred_reduced.json

`inverse.uncertainty.misfit_scale` reads a rejected fit's map at a rise of 4.5 x chi^2 / (m - n). That
asks for ring points the saved maps did not run: they count as flat (no rise), so the sigmas printed
are approximate, and the count of such points is printed.  Twins the test accepts are unchanged.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from inverse import transforms
from inverse.uncertainty import misfit_scale, posterior_map
from twin_coverage import inside, mapped_from


def remap(t: dict, m: dict, scale: float) -> tuple[np.ndarray, int]:
    """The covariance (physical units) of twin ``t``'s saved map ``m`` read again at misfit ``scale``,
    and how many of the ring points it asked for the saved map had not run (counted as flat)."""
    names = t['names']
    bnd = transforms.bounds_for(names, {n: tuple(b) for n, b in t['bounds'].items()})
    zb = transforms.to_unconstrained(t['params'], bnd)
    dd = transforms.jacobian_diag(zb, bnd)
    D = np.array([float(dd[k]) for k in names])
    saved = [(np.array([float(transforms.to_unconstrained(q['params'], bnd)[n]) for n in names]), q['rise'])
             for q in m['points'][1:]]
    missing = []

    def losses(zs):
        out = []
        for zi in zs:
            hit = [r for zz, r in saved if np.allclose(zz, zi, rtol=1e-7, atol=1e-9)]
            if hit:
                out.append(t['loss'] + hit[0])
            else:
                missing.append(zi)
                out.append(t['loss'])  # unknown: counted as flat (wider)
        return np.array(out)

    last = max(q['sigmas'] for q in m['points'])
    pm = posterior_map(losses, np.array([float(zb[n]) for n in names]), mapped_from(t, m) / np.outer(D, D), t['loss'],
                       last=last, scale=scale)
    return np.outer(D, D) * pm.cz, len(missing)


def report(path: str) -> None:
    """One line per twin of the saved file ``path`` whose map the chi^2 test rejects: old and new sigmas,
    whether the truth is inside 2 sigma before and after, and the ring points not run."""
    d = json.load(open(path))
    for i, t in enumerate(d['twins']):
        m = t['map'] if 'map' in t else t.get('uncertainty')
        if not m or m.get('rule') != 'map':
            continue
        sc = misfit_scale(t['loss'], len(t['measured']), len(t['names']))
        if sc == 1.0:
            continue
        new, missing = remap(t, m, sc)
        old = np.asarray(m['covariance'])
        a, b = inside(t['params'], old, t['names'], t['truth']), inside(t['params'], new, t['names'], t['truth'])
        print(f"{path.split('/')[-1]} twin {i}: loss {t['loss']:.2f} scale {sc:.2f}; sd old "
              f"{np.sqrt(np.diag(old)).round(5)} new {np.sqrt(np.diag(new)).round(5)}; inside {a['inside']} -> "
              f"{b['inside']}; |err|/sd {[round(v, 2) for v in a['sigmas'].values()]} -> "
              f"{[round(v, 2) for v in b['sigmas'].values()]}; points not run: {missing}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", help="twin_coverage.py JSON files (--out) with maps")
    for path in ap.parse_args(argv).files:
        report(path)


if __name__ == "__main__":
    main()
