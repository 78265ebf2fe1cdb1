"""The host loop around compiled chunks of steps: the one run core of `pdjax run`, the LAMMPS
comparison and the contact sizing of the pure forward.

A `Runner` starts a state and advances it chunk by chunk.  Between chunks it does the only things
that cannot be compiled: a contact list that overflowed is reallocated by the one growth rule
(`pdjax.sizing.grown_capacities`) and the chunk redone from its start, and with ``contact.fast = "auto"``
the fast nodes' search is switched on once list rebuilds dominate (`pdjax.sizing.fast_if_due`).  Drivers
do output, progress and checks around `Runner.advance`; the trajectory is the same in every driver
(tests/test_drivers.py).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from pdjax import integrator, interrupt, neighbor, partition, sizing
from pdjax.model import Config, Model, Params, State
from pdjax.observers import make_observer
from pdjax.terms import pmb

# Jitted chunks and observers of this process, and their ahead-of-time compiled chunks by argument
# signature: a notebook, a calibration or a test run that runs the same scene again compiles
# nothing.  Bounded, since each compiled program holds XLA:CPU code mappings (a new chunk length of
# the reduced plate adds about 370), and a process that reaches the kernel's vm.max_map_count (65530) dies
# inside XLA with a segmentation fault or an abort (late in a full test run, without the bound).
_PROGRAMS: OrderedDict[tuple, Callable] = OrderedDict()
_COMPILED: OrderedDict[tuple, Any] = OrderedDict()
_KEEP = 16


def _remember(cache: OrderedDict, key: tuple, make: Callable[[], Any]):
    if key in cache:
        cache.move_to_end(key)
    else:
        cache[key] = make()
        while len(cache) > _KEEP:
            cache.popitem(last=False)
    return cache[key]


def _program(kind: str, config: Config, n: int = 0) -> Callable:
    # keyed by the stretch function too: tests swap it to compare arithmetics
    make = {"chunk": lambda: integrator.make_chunk(config, n), "observer": lambda: make_observer(config),
            "setup": lambda: integrator.make_setup(config)}[kind]
    return _remember(_PROGRAMS, (kind, config, n, pmb.stretch), make)


def _signature(*args) -> tuple:
    leaves, tree = jax.tree.flatten(args)
    return tree, tuple((np.shape(a), jnp.result_type(a), getattr(a, "weak_type", False), getattr(a, "sharding", None))
                       for a in leaves)


def _compiled_chunk(config: Config, n: int, state: State, model: Model, params: Params):
    """The chunk of ``n`` steps compiled for these arguments' shapes and dtypes, once per process:
    ahead-of-time compilation has no in-memory cache of its own, so without this every new Runner
    of the same scene would compile its chunks again (or read them back from XLA's disk cache)."""
    return _remember(_COMPILED, (config, n, pmb.stretch, _signature(state, model, params)),
                     lambda: _program("chunk", config, n).lower(state, model, params).compile())


def compiled_chunks() -> list[tuple[Config, Any]]:
    """The compiled chunks this process holds, least recently used first: (config, compiled program)
    pairs, for inspection (a program's ``as_text()`` is its optimised HLO)."""
    return [(key[0], c) for key, c in _COMPILED.items()]


def clear_programs() -> None:
    """Forget this module's compiled programs (`pdjax.clear_caches` also clears JAX's)."""
    _PROGRAMS.clear()
    _COMPILED.clear()


class Runner:
    """Advances states of one model through compiled chunks, reallocating the contact list as needed.

    ``config`` is the current configuration (it grows when the list overflows, and switches the
    fast nodes' search on); ``compile_s``, ``step_s``, ``first_step_at`` (a `time.perf_counter`
    time), ``reallocations`` and ``switched_at`` (the step from which the fast nodes were searched,
    or None) describe what happened.  ``log`` receives a line for each reallocation and switch."""

    def __init__(self, model: Model, config: Config, params: Params, v0=None, *, n_nodes: int | None = None,
                 log: Callable[[str], None] | None = None):
        self.model, self.config, self.params, self.v0 = model, config, params, v0
        self.n_nodes = model.n if n_nodes is None else n_nodes
        self.log = log or (lambda _msg: None)
        self.compile_s = self.step_s = 0.0
        self.first_step_at: float | None = None
        self.reallocations = 0
        self.switched_at: int | None = None

    def start(self) -> State:
        """The state at step 0 (LAMMPS's set-up force call), with a contact list large enough for it."""
        start = lambda: jax.block_until_ready(integrator.initial_state(self.model, self.config, self.params, self.v0))
        state = interrupt.call(start)  # traced and compiled here: Ctrl-C must not wait for it
        if self.config.contact and bool(state.contact.overflow):
            self.config = sizing.grown_capacities(self.config, np.asarray(state.contact.need), self.n_nodes)
            self.reallocations += 1
            state = interrupt.call(start)
        return state

    def restore(self, state: State, grown: dict[str, int], reallocations: int = 0,
                switched_at: int | None = None) -> State:
        """``state`` (NumPy arrays, as `pdjax.output.checkpoint` reads it) made the state to advance,
        with the capacities and counters of the run it was saved from."""

        self.config = self.config.replace(**grown)
        self.reallocations, self.switched_at = reallocations, switched_at
        return partition.place_state(jax.tree.map(jnp.asarray, state), self.config.parallel.nodes)

    def advance(self, state: State, n: int) -> State:
        """``state`` advanced by ``n`` steps: one compiled chunk, redone with a larger contact list
        when it overflowed."""
        while True:
            chunk = self._chunk(n, state)
            t0 = time.perf_counter()
            new = interrupt.wait_ready(chunk(state, self.model, self.params))
            self.step_s += time.perf_counter() - t0
            if not (self.config.contact and bool(new.contact.overflow)):
                break
            self.config = sizing.grown_capacities(self.config, np.asarray(new.contact.need), self.n_nodes)
            state = self._rebuilt(state)
            self.reallocations += 1
            c = self.config
            self.log(f"contact list full before step {int(new.step)}: reallocated to {c.capacities.contact_rows} rows "
                     f"({c.capacities.contact_active} with partners) of {c.capacities.contact_capacity} partners, "
                     f"{c.capacities.cell_capacity} per cell row; redoing the chunk")
        if self.config.contact:
            builds = int(new.contact.builds) - int(state.contact.builds)
            switched = sizing.fast_if_due(self.config, builds, n, np.asarray(new.contact.need))
            if switched is not None:
                self.config = switched
                self.switched_at = int(new.step)
                new = self._rebuilt(new)
                self.log(f"contact list rebuilt at {builds} of the last {n} steps: from step {int(new.step)} "
                         f"the {switched.capacities.contact_fast} fastest nodes are searched at every step instead")
        return new

    def setup_again(self, state: State) -> State:
        """``state`` after LAMMPS's set-up of a later run command (`integrator.make_setup`)."""
        setup = _program("setup", self.config)
        return interrupt.call(lambda: jax.block_until_ready(setup(state, self.model, self.params)))

    def observe(self, state: State) -> dict:
        """The observables of ``state`` (`pdjax.observers`), under the current configuration."""
        observer = _program("observer", self.config)
        return interrupt.call(lambda: jax.block_until_ready(observer(state, self.model, self.params)))

    def _chunk(self, n: int, state: State) -> Callable:
        t0 = time.perf_counter()  # compiled ahead of the call, so that compile time is apart
        chunk = interrupt.call(lambda: _compiled_chunk(self.config, n, state, self.model, self.params))
        self.compile_s += time.perf_counter() - t0
        if self.first_step_at is None:
            self.first_step_at = time.perf_counter()
        return chunk

    def _rebuilt(self, state: State) -> State:
        """``state`` with a list of the current capacities built at its positions (the build count and
        the largest needs so far carried over)."""
        lst = integrator.build_contact_list(self.model, self.config, state.u, state.contact.x_ref)
        old = state.contact
        state = state._replace(contact=lst._replace(builds=old.builds, need=neighbor.max_need(lst.need, old.need)))
        return partition.place_state(state, self.config.parallel.nodes)  # a split plate: the layout its chunks compiled for
