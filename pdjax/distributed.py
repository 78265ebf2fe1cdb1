"""Several processes, on one host or many: `jax.distributed` for pdjax's batches.

    PDJAX_COORDINATOR=host0:12355 PDJAX_NUM_PROCESSES=2 PDJAX_PROCESS_ID=0 pdjax calibrate fit.toml --distributed
    srun -n 8 pdjax calibrate fit.toml --distributed          # SLURM: jax.distributed finds the rest itself

`initialize` starts `jax.distributed` once, before anything touches a device.  After it, `jax.devices()`
lists every process's devices, so the default mesh of `pdjax.forward.make_forward` (devices="auto") spans
them all and `Forward.map` splits a batch over the processes (`pdjax.devices`); every process gets the
whole result and makes the same decisions from it, so each runs the same calibration loop, and only
the first (`is_primary`) prints and writes files.

Every setting is checked before JAX is asked to join (a port out of range made the join wait with no end),
and the join gives up after ``PDJAX_DISTRIBUTED_TIMEOUT`` seconds (default `DEFAULT_TIMEOUT_S`), naming
the coordinator and what to check.
"""

from __future__ import annotations

import errno
import inspect
import os
import socket
import sys
import time

ENV = ("PDJAX_COORDINATOR", "PDJAX_NUM_PROCESSES", "PDJAX_PROCESS_ID")
TIMEOUT_ENV = "PDJAX_DISTRIBUTED_TIMEOUT"
DEFAULT_TIMEOUT_S = 300  # jax.distributed's own default: the other processes of a batch job may start late
_started = False


class DistributedError(RuntimeError):
    """The processes cannot be started as asked (a missing or malformed setting, or a cluster not joined)."""


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, timeout: int | None = None) -> None:
    """Start `jax.distributed`: from the arguments, else from the environment variables
    ``PDJAX_COORDINATOR`` (host:port of process 0), ``PDJAX_NUM_PROCESSES`` and ``PDJAX_PROCESS_ID``,
    else from a cluster JAX detects itself (SLURM, Open MPI, ...).  ``timeout`` (default
    ``PDJAX_DISTRIBUTED_TIMEOUT``, else `DEFAULT_TIMEOUT_S`) bounds the wait for the other processes, in
    seconds.  On CPUs the processes exchange data through gloo.  A second call does nothing."""
    global _started
    if _started:
        return
    addr, n, i = settings(coordinator, num_processes, process_id)
    seconds = join_timeout(timeout)
    if addr is not None:  # JAX aborts the process (no exception) when a join times out: find out first
        _check_reachable(addr, n, i, seconds)
        print(f"pdjax: process {i} of {n} joining the cluster at coordinator {addr} (waits up to {seconds} s for the "
              f"others; {TIMEOUT_ENV})", file=sys.stderr, flush=True)
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPUs: no collectives otherwise
    kwargs = {"coordinator_address": addr, "num_processes": n, "process_id": i} if addr is not None else {}
    if "initialization_timeout" in inspect.signature(jax.distributed.initialize).parameters:
        kwargs["initialization_timeout"] = seconds
    try:
        jax.distributed.initialize(**kwargs)
    except (RuntimeError, ValueError) as e:
        raise DistributedError(_join_failed(addr, n, seconds, e)) from None
    _started = True


def settings(coordinator=None, num_processes=None, process_id=None) -> tuple[str | None, int | None, int | None]:
    """(coordinator, num_processes, process_id) from the arguments, else the environment, checked: all
    three or none (a cluster JAX detects), ``HOST:PORT`` with a port 1 to 65535, ``num_processes >= 1``,
    ``0 <= process_id < num_processes``; `DistributedError` names the setting, its value and the range."""
    given = {"coordinator": coordinator, "num_processes": num_processes, "process_id": process_id}
    source = {k: k for k in given}  # where each value came from, as the message names it
    for (name, value), env in zip(list(given.items()), ENV):
        if value is None and os.environ.get(env):
            given[name], source[name] = os.environ[env], env
    explicit = [k for k, v in given.items() if v is not None]
    if explicit and len(explicit) < 3:
        missing = [e for k, e in zip(given, ENV) if given[k] is None]
        raise DistributedError(f"distributed: {', '.join(explicit)} given but not {', '.join(missing)}: give all three "
                               "(a coordinator host:port, the number of processes and this one's id), or none under "
                               "a cluster manager JAX detects (SLURM, Open MPI)")
    if not explicit:
        return None, None, None
    n = _integer(source["num_processes"], given["num_processes"], 1, None)
    i = _integer(source["process_id"], given["process_id"], 0, n - 1, f" (num_processes = {n})")
    _check_address(source["coordinator"], given["coordinator"])
    return str(given["coordinator"]).strip(), n, i


def join_timeout(timeout: int | None = None) -> int:
    """Seconds to wait for the other processes: ``timeout``, else ``PDJAX_DISTRIBUTED_TIMEOUT``, else the default."""
    if timeout is None and os.environ.get(TIMEOUT_ENV):
        return _integer(TIMEOUT_ENV, os.environ[TIMEOUT_ENV], 1, None, " (seconds to wait for the other processes)")
    return DEFAULT_TIMEOUT_S if timeout is None else _integer("timeout", timeout, 1, None, " (seconds)")


def _integer(name: str, v, lo: int, hi: int | None, note: str = "") -> int:
    """``v`` (an int, or the text of one from the environment) within lo..hi, else a DistributedError."""
    allowed = f"an integer >= {lo}" if hi is None else f"in {lo}..{hi}"
    try:
        k = v if isinstance(v, int) and not isinstance(v, bool) else int(str(v).strip())
    except ValueError:
        raise DistributedError(f"{name} = {v!r}: must be {allowed}{note}") from None
    if k < lo or (hi is not None and k > hi):
        raise DistributedError(f"{name} = {k}: must be {allowed}{note}")
    return k


def _check_address(name: str, addr) -> None:
    """HOST:PORT with a non-empty host and a port 1 to 65535 (an IPv6 host in brackets: [::1]:12355)."""
    text = str(addr).strip()
    host, sep, port = text.rpartition(":")
    if not sep or not host or any(c.isspace() for c in text):
        raise DistributedError(f"{name} = {addr!r}: must be host:port, e.g. localhost:12355 (process 0's host name or "
                               "address and a free port)")
    if not (port.isdigit() and 1 <= int(port) <= 65535):
        raise DistributedError(f"{name} = {addr!r}: the port {port!r} must be an integer from 1 to 65535, e.g. "
                               "localhost:12355")


def _check_reachable(addr: str, n: int, i: int, seconds: int) -> None:
    """Process 0 must be able to open the coordinator's port; every other process must reach it within
    ``seconds`` (process 0 may start a little later).  A DistributedError says what is wrong."""
    host, port = addr.rpartition(":")[::2]
    host = host.strip("[]")
    try:
        socket.getaddrinfo(host, int(port), type=socket.SOCK_STREAM)
    except OSError as e:
        raise DistributedError(f"coordinator = {addr!r}: the host {host!r} does not resolve ({e}); give process 0's "
                               "host name or address") from None
    if i == 0:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            try:
                s.bind(("", int(port)))
            except OSError as e:
                if e.errno in (errno.EADDRINUSE, errno.EACCES):
                    why = "in use by another program" if e.errno == errno.EADDRINUSE else "reserved (below 1024)"
                    raise DistributedError(f"coordinator = {addr!r}: process 0 serves the cluster on port {port}, "
                                           f"which is {why}; choose another port for every process") from None
        return
    deadline = time.monotonic() + seconds
    while True:
        try:
            socket.create_connection((host, int(port)), timeout=1.0).close()
            return
        except OSError as e:
            if time.monotonic() >= deadline:
                raise DistributedError(_join_failed(addr, n, seconds, e)) from None
        time.sleep(0.25)


def _join_failed(addr: str | None, n: int | None, seconds: int, e: Exception) -> str:
    """The message of a join that failed or timed out: the address, and what to check."""
    why = (str(e).strip().splitlines() or [type(e).__name__])[0][:300]
    if addr is None:
        return (f"jax.distributed could not start from the cluster's environment ({why}); outside SLURM or Open "
                f"MPI give the coordinator, the number of processes and this process's id ({', '.join(ENV)})")
    host, port = addr.rpartition(":")[::2]
    return (f"distributed: could not join the cluster at coordinator {addr} within {seconds} s ({why}); check that "
            f"process 0 runs with the same coordinator and num_processes = {n}, that {host} is process 0's host and "
            f"port {port} is free there and reachable from here (firewall), and that all {n} processes were "
            f"started; {TIMEOUT_ENV}=SECONDS waits longer")


def is_primary() -> bool:
    """This process prints and writes: the first one (or the only one)."""
    import jax

    return jax.process_index() == 0
