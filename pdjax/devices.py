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

import os
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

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


def split_map(local: Callable, mesh: Mesh, whole: tuple, batch: Mapping[str, Any]) -> Any:
    """``local(*whole, batch)`` with ``batch`` (arrays with a leading batch axis) split over ``mesh``'s
    devices, ``whole`` given to every device: the batch is padded with copies of its last member to a
    multiple of the device count and the padding's results dropped, so ``local`` must treat members
    independently (under vmap the copies repeat the last member's rebuild decisions: they change nothing)."""
    n = len(next(iter(batch.values())))
    pad = padded_size(n, mesh) - n
    batch = {k: jnp.concatenate([v, jnp.repeat(v[-1:], pad, axis=0)]) for k, v in batch.items()}
    run = jax.shard_map(local, mesh=mesh, in_specs=(P(),) * len(whole) + (P(DEVICE_AXIS),),
                        out_specs=P(DEVICE_AXIS), check_vma=False)
    return jax.tree_util.tree_map(lambda x: x[:n], run(*whole, batch))


def pick(count: int | str) -> list | None:
    """The first ``count`` devices of the default backend (``"all"``: every one; 1: None, one device),
    for command-line flags.  Asking for more than there are names what there is and, on a CPU, how
    to get more (forced host devices share its cores: for tests, not speed)."""
    have = jax.devices()
    if count == "all":
        return have if len(have) > 1 else None
    try:
        k = int(count)
    except (TypeError, ValueError):
        raise ValueError(f"devices = {count!r}: must be a whole number >= 1 or 'all'") from None
    if k < 1:
        raise ValueError(f"devices = {k}: must be >= 1 (or 'all')")
    if k > len(have):
        hint = (f"; on a CPU, XLA_FLAGS=--xla_force_host_platform_device_count={k} set before starting gives {k} "
                "host devices (which share its cores)") if have[0].platform == "cpu" else ""
        raise ValueError(f"devices = {k}: this process has {len(have)} {have[0].platform} device(s){hint}")
    return have[:k] if k > 1 else None


def first_devices(count: int) -> list:
    """The first ``count`` devices for a benchmark of several devices; on a CPU (``JAX_PLATFORMS``
    unset or cpu) forced host devices are asked for first (``XLA_FLAGS``), which works only before
    the JAX backend has started.  Exits with a message when there are fewer."""
    if "cpu" in os.environ.get("JAX_PLATFORMS", "cpu"):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={count}").strip()
    have = jax.devices()
    if len(have) < count:
        raise SystemExit(f"{len(have)} devices, not {count} (on a CPU, start from a fresh process: the forced host "
                         "devices must be asked for before JAX starts)")
    return have[:count]
