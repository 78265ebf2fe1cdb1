"""Several processes, on one host or many: `jax.distributed` for pdjax's batches.

    PDJAX_COORDINATOR=host0:12355 PDJAX_NUM_PROCESSES=2 PDJAX_PROCESS_ID=0 pdjax calibrate fit.toml --distributed
    srun -n 8 pdjax calibrate fit.toml --distributed          # SLURM: jax.distributed finds the rest itself

`initialize` starts `jax.distributed` once, before anything touches a device.  After it, `jax.devices()`
lists every process's devices, so the default mesh of `pdjax.forward.make_forward` (devices="auto") spans
them all and `Forward.map` splits a batch over the processes (`pdjax.devices`); every process gets the
whole result and makes the same decisions from it, so each runs the same calibration loop, and only
the first (`is_primary`) prints and writes files.
"""

from __future__ import annotations

import os

ENV = ("PDJAX_COORDINATOR", "PDJAX_NUM_PROCESSES", "PDJAX_PROCESS_ID")
_started = False


class DistributedError(RuntimeError):
    """The processes cannot be started as asked (a missing or malformed setting)."""


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None) -> None:
    """Start `jax.distributed`: from the arguments, else from the environment variables
    ``PDJAX_COORDINATOR`` (host:port of process 0), ``PDJAX_NUM_PROCESSES`` and ``PDJAX_PROCESS_ID``,
    else from a cluster JAX detects itself (SLURM, Open MPI, ...).  On CPUs the processes exchange
    data through gloo.  A second call does nothing."""
    global _started
    if _started:
        return
    given = {"coordinator": coordinator, "num_processes": num_processes, "process_id": process_id}
    for (name, value), env in zip(list(given.items()), ENV):
        if value is None and os.environ.get(env):
            given[name] = os.environ[env]
    for name in ("num_processes", "process_id"):
        v = given[name]
        if v is not None:
            try:
                given[name] = int(v)
            except (TypeError, ValueError):
                raise DistributedError(f"{name} = {v!r}: must be an integer") from None
    n, i, addr = given["num_processes"], given["process_id"], given["coordinator"]
    explicit = [k for k, v in given.items() if v is not None]
    if explicit and len(explicit) < 3:
        missing = [e for k, e in zip(given, ENV) if given[k] is None]
        raise DistributedError(f"distributed: {', '.join(explicit)} given but not {', '.join(missing)}: give all three "
                               "(a coordinator host:port, the number of processes and this one's id), or none under "
                               "a cluster manager JAX detects (SLURM, Open MPI)")
    if n is not None and not n >= 1:
        raise DistributedError(f"num_processes = {n}: must be >= 1")
    if i is not None and not 0 <= i < n:
        raise DistributedError(f"process_id = {i}: must be in 0..{n - 1} (num_processes = {n})")
    if addr is not None and (":" not in addr or not addr.rsplit(":", 1)[1].isdigit()):
        raise DistributedError(f"coordinator = {addr!r}: must be host:port, e.g. localhost:12355")
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPUs: no collectives otherwise
    try:
        if explicit:
            jax.distributed.initialize(coordinator_address=addr, num_processes=n, process_id=i)
        else:
            jax.distributed.initialize()
    except (RuntimeError, ValueError) as e:
        raise DistributedError(f"jax.distributed could not start: {e}; give the coordinator, the number of "
                               f"processes and this process's id ({', '.join(ENV)})") from None
    _started = True


def is_primary() -> bool:
    """This process prints and writes: the first one (or the only one)."""
    import jax

    return jax.process_index() == 0
