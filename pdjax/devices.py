"""Batches over devices: the mesh that `pdjax.forward.Forward.map` splits its batch over.

    fwd = make_forward(sim)                       # all of jax.devices() when there are several
    fwd = make_forward(sim, devices=jax.devices()[:2])
    fwd.map({"speed": speeds})                    # members 0..B/2 on one device, the rest on the other

A batch of runs (calibration targets x impact points, a parameter map, a speed sweep) is independent
member by member, so it splits over a one-dimensional mesh without communication: each device runs
its share with the same per-device program (`jax.shard_map`), the batch padded with copies of its
last member to a multiple of the device count.  With ``vectorize=True`` the members of a device share
the contact list's rebuild decisions with every other device's (one psum over both axes a step), so
the result does not depend on how the batch was split.  The devices may span processes
(`jax.distributed`): the mesh is then global and every process sees the whole result.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import numpy as np
from jax.sharding import Mesh

DEVICE_AXIS = "pdjax_devices"  # the mesh axis the batch is split over


def batch_mesh(devices: Sequence[Any] | str | None = "auto") -> Mesh | None:
    """The one-dimensional mesh of ``devices`` over `DEVICE_AXIS`, or None for a single device (no
    sharding: the plain single-device program).  ``"auto"``: every device of the default backend
    (`jax.devices()`, all processes' under `jax.distributed`); None or one device: no mesh."""
    if devices is None:
        return None
    if isinstance(devices, str):
        if devices != "auto":
            raise ValueError(f"devices = {devices!r}: must be 'auto' (every device of jax.devices()), None (one "
                             "device) or a list of jax devices")
        devices = jax.devices()
    devices = list(devices)
    if not devices:
        raise ValueError("devices = []: give at least one jax device (jax.devices()), 'auto' or None")
    kinds = {d.platform for d in devices}
    if len(kinds) > 1:
        raise ValueError(f"devices: all must be of one platform, got {', '.join(sorted(kinds))}")
    if len(set(devices)) != len(devices):
        raise ValueError("devices: a device is listed twice")
    if len(devices) == 1:
        return None
    return Mesh(np.array(devices), (DEVICE_AXIS,))


def padded_size(n: int, mesh: Mesh | None) -> int:
    """The batch size ``n`` rounded up to a multiple of the mesh's device count."""
    k = 1 if mesh is None else mesh.size
    return -(-n // k) * k
