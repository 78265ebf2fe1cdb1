"""Is the smooth model's slope of the peak deflection a usable prior for the sharp model's walk?

With sharp residuals, a calibration steers its fitted trend by the smooth model's slopes of the metrics in
`inverse.targets.PRIOR_METRICS` only.  This compares, on the reduced plate (2,205 nodes) at 250 m/s over 300
steps (float64), d(peak deflection)/d(s00) of the smooth model (frozen gradient, the calibration's default,
forward mode) with central differences (+-5 %) of the sharp model, and the perforation radius's alike.

    python studies/deflection/peak_slopes.py
"""

import jax

import pdjax
from pdjax.forward import make_forward
from pdjax.smooth_metrics import Temperatures

REDUCED = ["target.radius=0.006", "clamp.0.radius=0.005", "run.steps=300", "indenter.velocity=[0,-250,0]"]


def main():
    pdjax.enable_x64()
    sim = pdjax.setup(pdjax.load_scene("plate-impact", REDUCED))
    smooth = make_forward(sim, deflection=True, damage="smooth", gradient="frozen")
    sharp = make_forward(sim, deflection=True, damage="sharp", temperatures=Temperatures(0.0, 0.0, 0.0))
    f = lambda s: (lambda o: (o.peak_deflection, o.perforation_radius))(smooth({"s00": s}))  # noqa: E731
    print("s00      smooth d(peak)/ds00  sharp FD    smooth d(radius)/ds00  sharp FD    peak smooth/sharp (mm)")
    for s00 in (0.0050, 0.0055, 0.0060, 0.0065, 0.0070, 0.0075):
        slope = jax.jacfwd(f)(s00)
        hi, lo = sharp({"s00": 1.05 * s00}), sharp({"s00": 0.95 * s00})
        fd = [(float(getattr(hi, k)) - float(getattr(lo, k))) / (0.1 * s00) for k in ("peak_deflection", "perforation_radius")]
        print(f"{s00:.4f}   {float(slope[0]):+.3g}            {fd[0]:+.3g}    {float(slope[1]):+.3g}               "
              f"{fd[1]:+.3g}    {1e3 * float(f(s00)[0]):.4f} / {1e3 * float(sharp({'s00': s00}).peak_deflection):.4f}")


if __name__ == "__main__":
    main()
