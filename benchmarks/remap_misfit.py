"""The saved maps of the twins the chi^2 test rejects, read again with the misfit scale (no runs).

    python benchmarks/remap_misfit.py benchmarks/twin_coverage_reduced.json benchmarks/twin_coverage_centred_reduced.json

`inverse.uncertainty.misfit_scale` reads a rejected fit's map at a rise of 4.5 x chi^2 / (m - n). That
asks for ring points the saved maps did not run: they count as flat (no rise), so the sigmas printed
are approximate, and the count of such points is printed.  Twins the test accepts are unchanged.
"""
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from inverse import transforms
from inverse.uncertainty import posterior_map, misfit_scale
from twin_coverage import inside, _mapped_from

for f in sys.argv[1:]:
    d = json.load(open(f))
    for i, t in enumerate(d['twins']):
        m = t['map'] if 'map' in t else t.get('uncertainty')
        if not m or m.get('rule') != 'map':
            continue
        sc = misfit_scale(t['loss'], len(t['measured']), len(t['names']))
        if sc == 1.0:
            continue
        names = t['names']
        bnd = transforms.bounds_for(names, {n: tuple(b) for n, b in t['bounds'].items()})
        zb = transforms.to_unconstrained(t['params'], bnd)
        dd = transforms.jacobian_diag(zb, bnd); D = np.array([float(dd[k]) for k in names])
        saved = [(np.array([float(transforms.to_unconstrained(q['params'], bnd)[n]) for n in names]), q['rise']) for q in m['points'][1:]]
        missing = []
        def losses(zs):
            out = []
            for zi in zs:
                hit = [r for zz, r in saved if np.allclose(zz, zi, rtol=1e-7, atol=1e-9)]
                if hit: out.append(t['loss'] + hit[0])
                else: missing.append(zi); out.append(t['loss'])  # unknown: counted as flat (wider)
            return np.array(out)
        last = max(q['sigmas'] for q in m['points'])
        pm = posterior_map(losses, np.array([float(zb[n]) for n in names]), _mapped_from(t, m) / np.outer(D, D), t['loss'], last=last, scale=sc)
        new = np.outer(D, D) * pm.cz
        old = np.asarray(m['covariance'])
        a, b = inside(t['params'], old, names, t['truth']), inside(t['params'], new, names, t['truth'])
        print(f"{f.split('/')[-1]} twin {i}: loss {t['loss']:.2f} scale {sc:.2f}; sd old "
              f"{np.sqrt(np.diag(old)).round(5)} new {np.sqrt(np.diag(new)).round(5)}; inside {a['inside']} -> {b['inside']}; "
              f"|err|/sd {[round(v,2) for v in a['sigmas'].values()]} -> {[round(v,2) for v in b['sigmas'].values()]}; "
              f"points not run: {len(missing)}")
