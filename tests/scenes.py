"""Scenes the tests share: the calibration plate cut down, and the 147-node disc.

- ``SMALL_PLATE``: plate-impact's plate cut to radius 4 mm, clamped beyond 3 mm (985 nodes), the size most
  tests run;
- ``REDUCED_PLATE``: radius 6 mm, clamped beyond 5 mm (2,205 nodes, the plate of pdjax/validation/scripts/in.plate-alpha0
  and of the reduced calibration benchmarks);
- `disc`: the 147-node disc the command-line and file tests run: no contact, the JAX bond kernel (no
  compiled kernels to build), 20 steps with a frame every 10, a few seconds a run.
"""

SMALL_PLATE = ["target.radius=0.004", "clamp.0.radius=0.003"]
REDUCED_PLATE = ["target.radius=0.006", "clamp.0.radius=0.005"]


import copy

A = 5e-4  # lattice spacing (m)
_DISC = {
    "description": "147-node disc",
    "material": {"density": 2700.0, "micromodulus": 7.8092e22, "horizon": 3.0001 * A, "s00": 0.00627},
    "lattice": {"spacing": A},
    "target": {"shape": "cylinder", "axis": "y", "center": [0.0, 0.0], "radius": 2e-3, "lo": -1e-3, "hi": 0.0},
    "indenter": {"radius": 1e-3, "stiffness": 1e19, "center": [0.0, 0.95e-3, 0.0], "velocity": [0.0, -100.0, 0.0]},
    "run": {"dt": 5e-8, "steps": 20, "output_every": 10, "bond_kernel": "jax"},
    "terms": {"contact": False},
}


def disc(name: str, **tables) -> dict:
    """The disc's scene table named ``name`` (a fresh copy), with ``tables`` added or replacing its own."""
    return {"name": name, **copy.deepcopy(_DISC), **copy.deepcopy(tables)}
