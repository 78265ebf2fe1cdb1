"""The impact simulation as a pure function of its physical parameters, for jax.grad / jax.vmap / jax.jit.

    sim = pdjax.setup(pdjax.load_scene("plate-impact", ["damage.model=smooth"]))
    fwd = make_forward(sim).sized_for([{"speed": 200.0}, {"speed": 400.0}])
    out = fwd({"s00": 0.006, "alpha": 0.25})           # an Outcome of arrays
    g = jax.grad(lambda th: fwd(th).perforation_radius)({"s00": 0.006, "alpha": 0.25})
    radii = fwd.map({"speed": jnp.array([200.0, 300.0, 400.0])}).perforation_radius    # one vmapped call

``theta`` is a dict naming any subset of `PARAMETERS` (the fields of `pdjax.model.Params`, plus
``speed``, the indenter's speed along the scene's direction of motion); the scene gives the rest.
Lattice, bonds, the enabled terms and array capacities are static.

The step is `pdjax.integrator.make_step` of the scene's `Config`, the one `pdjax run` and the LAMMPS
comparison use, with the scene's ``run.arithmetic``: the same scene gives the same trajectory in every
driver (tests/test_drivers.py).  LAMMPS's arithmetic sets r - r0 to zero below 2.2e-16 m; that dead
band is differentiated as the identity (`pdjax.terms.pmb.stretch_absolute`), so gradients see the
displacement form's derivative.  What differs from `pdjax.simulation.run`, and why:
- reverse mode goes through ``jax.checkpoint``: the run is a lax.scan over chunks of ``chunk`` steps,
  each chunk checkpointed (only its start state is kept), and inside a recomputed chunk each step is
  checkpointed again, so memory grows with steps / chunk + chunk states, not with the step count;
- there is no Python between chunks, so a contact list that fills up cannot be reallocated during
  the run: `Outcome.overflow` says so, `Forward.check` raises, and `Forward.sized_for` sizes the
  capacities beforehand, from one run per parameter set through `pdjax run`'s run core;
- no stability guard either: `Outcome.finite` is False when the state blew up (`Forward.check`).

How long a gradient stays useful.  Fracture is unstable: a bond in its breaking band sheds load onto
its neighbours and pulls them into theirs, and the exact derivative of the smooth model follows that
feedback.  It matches finite differences until the plate starts to perforate, then grows about tenfold
every 50 steps and describes round-off-scale wiggles of a rough landscape, not its trend
(docs/differentiable.md; measured by studies/smooth-gradients/gradient_horizon.py in studies/smooth-gradients/README.md).
Two remedies, both here:
- take the metric when the hole has formed, not at the end of a long run: `hole_steps` gives the steps
  the indenter needs to clear the plate, by which the perforation radius has settled;
- ``gradient="frozen"``: breaking reads the stretch through ``stop_gradient``, so the derivative keeps
  the direct effect of s00 and alpha on which bonds break along the computed trajectory and drops the
  load-shedding feedback.  It is biased (the derivative of no function), stays bounded for hundreds of
  steps after perforation and follows the large-scale trend of the radius; the debris collisions of a
  much longer run make it grow too.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pdjax import forward_sizing, integrator, neighbor, sanity, settling, sizing, smooth_metrics, stability
from pdjax.devices import DEVICE_AXIS, batch_mesh, split_map
from pdjax.model import Config, Model, Params, State
from pdjax.observers import make_observer
from pdjax.terms import breakage

# re-exported: studies, tests and users' scripts take them from here, beside make_forward
from pdjax.settling import SETTLE_EVERY, SETTLE_WINDOW, SettledRun, Settling, settled_at  # noqa: F401
from pdjax.transit import hole_steps  # noqa: F401

PARAMETERS = Params._fields + ("speed",)
BATCH_AXIS = "pdjax_batch"  # the vmap axis of Forward.map


class Outcome(NamedTuple):
    """What one simulation returns (float arrays unless stated).

    perforation_radius, back_face_deflection (m), ejected_fraction, mean_damage: the smooth metrics
    (`pdjax.smooth_metrics`); peak_deflection and permanent_deflection (m): theirs of the nodes'
    deflections followed at every step (`pdjax.deflection`; the window the last half of the steps),
    NaN unless the forward follows them (``make_forward(..., deflection=True)``);
    damage [N]: per node (mu-weighted with smooth damage); u, v [3, N]: final displacement, velocity;
    kinetic_energy (J); absorbed_energy (J): the work the indenter did on the body, what a projectile
    whose speed barely changes would lose (the integral of the reaction force times the speed; the
    energy balance of tests/test_energy.py); energy_history [steps]: that work after every step
    (index s - 1 for step s, `Forward.history_steps`; its differences are the reaction force's
    impulse per step times the speed); energy_excess (J): the energy at the end less the energy
    at the start and the indenter's work, what `pdjax run`'s guard watches, and energy_budget (J):
    |start energy| + |work| (`Forward.check` calls a run whose excess exceeds its budget unstable);
    finite (bool): no NaN/inf in the final state; overflow
    (bool): the contact list ran out of room (the run is then invalid, see `Forward.sized_for`); contact_need: the
    capacities it needed (`pdjax.neighbor.ContactNeed`, named by the Config fields they size);
    contact_builds: how often it was built (with the compiled contact search, which keeps no list and
    cannot overflow, 0 and False)."""

    perforation_radius: jnp.ndarray
    back_face_deflection: jnp.ndarray
    ejected_fraction: jnp.ndarray
    mean_damage: jnp.ndarray
    damage: jnp.ndarray
    u: jnp.ndarray
    v: jnp.ndarray
    kinetic_energy: jnp.ndarray
    absorbed_energy: jnp.ndarray
    energy_history: jnp.ndarray
    energy_excess: jnp.ndarray
    energy_budget: jnp.ndarray
    finite: jnp.ndarray
    overflow: jnp.ndarray
    contact_need: neighbor.ContactNeed
    contact_builds: jnp.ndarray
    peak_deflection: jnp.ndarray = None
    permanent_deflection: jnp.ndarray = None


class ForwardError(RuntimeError):
    """A differentiable run is not usable (blew up, or its contact list overflowed)."""


def merge(base: Params, theta: Mapping[str, Any], direction, config: Config | None = None) -> Params:
    """``base`` with the entries of ``theta`` put in (``speed`` along ``direction``)."""
    unknown = sorted(set(theta) - set(PARAMETERS))
    if unknown:
        raise KeyError(f"parameter '{unknown[0]}' is not one pdjax can vary; allowed: {', '.join(PARAMETERS)}")
    if config is not None and "alpha" in theta and not config.s0_history:
        raise KeyError("parameter 'alpha' has no effect here: the scene's alpha is 0, so the s0 history (Eq. 8) is "
                       "compiled out; build the forward with make_forward(sim, alpha=True)")
    if "speed" in theta and "indenter_velocity" in theta:
        raise KeyError("give 'speed' or 'indenter_velocity', not both")
    new = {}
    for k, v in theta.items():
        if k == "speed":
            new["indenter_velocity"] = jnp.asarray(v, base.indenter_velocity.dtype) * jnp.asarray(direction, base.indenter_velocity.dtype)
        else:
            ref = getattr(base, k)
            new[k] = jnp.broadcast_to(jnp.asarray(v, ref.dtype), jnp.shape(ref))
    return base._replace(**new)


def _simulate(model: Model, p: Params, v0, *, config: Config, steps: int, chunk: int, remat: str,
              metric: Callable) -> Outcome:
    step = integrator.make_step(config)
    if remat == "nested":
        step = jax.checkpoint(step)

    def steps_of(n):
        def run(state: State, model: Model, p: Params):
            def one(s, _):
                s = step(s, model, p)
                return s, s.indenter_work
            return jax.lax.scan(one, state, None, length=n)
        return run

    def advance(state: State, n: int, works: list) -> State:
        n_chunks, rest = divmod(n, chunk)
        if n_chunks:
            block = steps_of(chunk)
            if remat in ("nested", "chunk"):
                block = jax.checkpoint(block)
            state, w = jax.lax.scan(lambda s, _: block(s, model, p), state, None, length=n_chunks)
            works.append(w.reshape(-1))
        if rest:
            state, w = steps_of(rest)(state, model, p)
            works.append(w)
        return state

    state = integrator.initial_state(model, config, p, v0)
    observe = make_observer(config)  # the energy balance of pdjax run's guard, at the start and the end
    e_start = observe(state, model, p)["total_energy"]
    works = []  # the indenter's work after every step: the reaction-force history (a scalar a step costs nothing)
    followed = config.deflection_axis is not None
    half = steps // 2 if followed else 0  # the permanent deflection's window: the last half (pdjax.deflection)
    state = advance(state, half, works)
    total_half = state.deflection.total if followed else None
    state = advance(state, steps - half, works)
    excess = observe(state, model, p)["total_energy"] - e_start - state.indenter_work
    budget = jnp.abs(e_start) + jnp.abs(state.indenter_work)
    live = integrator.live_bonds(config, state, model, p)
    dmg = breakage.damage(live, model.family)
    if config.parallel.nodes is not None:  # a split plate: its padding nodes are left out (pdjax.partition)
        real = config.parallel.nodes.real
        state, dmg = state._replace(u=real(state.u), v=real(state.v)), real(dmg)
        model = dataclasses.replace(model, volume=real(model.volume))
    peak = mean = None
    if followed:
        cut = (lambda a: a) if config.parallel.nodes is None else config.parallel.nodes.real
        peak, mean = cut(state.deflection.peak), cut(state.deflection.total - total_half) / (steps - half)
    m = metric(state.u, dmg, peak, mean)
    nan = jnp.full((), jnp.nan, state.u.dtype)
    v2 = jnp.sum(state.v * state.v, axis=0)
    finite = jnp.all(jnp.isfinite(state.u)) & jnp.all(jnp.isfinite(state.v))
    if config.contact:
        overflow, need, builds = state.contact.overflow, state.contact.need, state.contact.builds
    else:
        overflow, builds = jnp.asarray(False), jnp.zeros((), jnp.int32)
        need = neighbor.ContactNeed(*[jnp.zeros((), jnp.int32)] * len(neighbor.ContactNeed._fields))
    return Outcome(perforation_radius=m["perforation_radius"], back_face_deflection=m["back_face_deflection"],
                   peak_deflection=m.get("peak_deflection", nan), permanent_deflection=m.get("permanent_deflection", nan),
                   ejected_fraction=m["ejected_fraction"], mean_damage=m["mean_damage"], damage=dmg,
                   u=state.u, v=state.v, kinetic_energy=0.5 * p.density * jnp.sum(model.volume * v2),
                   absorbed_energy=state.indenter_work, energy_history=jnp.concatenate(works),
                   energy_excess=excess, energy_budget=budget, finite=finite, overflow=overflow, contact_need=need, contact_builds=builds)


@functools.partial(jax.jit, static_argnames="vectorize")
def _map(fwd: "Forward", theta, batch, vectorize: bool) -> Outcome:
    """`Forward.map` compiled as one program, called or traced, on one device or split over several:
    the same program whichever, so a split batch equals the unsplit one bit for bit."""
    return fwd._map(theta, batch, vectorize)


class PlateGeometry(NamedTuple):
    """What the metrics read of the plate: reference positions [N, 3], lattice spacing (m), thickness (m)
    and the impact axis."""

    x0: np.ndarray
    spacing: float
    thickness: float
    axis: int


class _Host:
    """Host-side data carried as static metadata, compared by identity (NumPy arrays do not hash)."""

    def __init__(self, value):
        self.value = value


@dataclass(frozen=True, eq=False)  # hashed by identity, so that jax.jit(forward) works
class Forward:
    """``forward(theta) -> Outcome``: a pure function of the parameters in ``theta`` (see module doc).

    Build it with `make_forward`.  Attributes: the discretised ``model``, the scene's ``params``, the
    static ``config``, ``steps``, ``chunk`` (steps per checkpointed chunk) and ``remat``.

    A Forward is also a pytree whose leaves are the model's and the parameters' arrays, so it can be
    an argument of a jitted function, ``jax.jit(lambda fwd, th: fwd(th))(fwd, th)``; closing over it
    instead makes those arrays constants of the compiled program (slower to compile, same result)."""

    model: Model
    params: Params
    config: Config
    steps: int
    chunk: int
    remat: str
    direction: tuple
    v0: Any
    temperatures: smooth_metrics.Temperatures
    _fn: Callable = dataclasses.field(repr=False, compare=False)
    _geometry: _Host = dataclasses.field(repr=False, compare=False)
    _fn_batched: Callable = dataclasses.field(repr=False, compare=False, default=None)
    sized_key: Any = dataclasses.field(repr=False, compare=False, default=None)  # forward_sizing.sizing_key of its sizing
    mesh: Any = None  # `pdjax.devices.batch_mesh`: the devices map splits its batch over (None: one device)

    def __call__(self, theta: Mapping[str, Any] | None = None) -> Outcome:
        return self._fn(self.model, self.full_params(theta or {}), self.v0)

    def map(self, batch: Mapping[str, Any], theta: Mapping[str, Any] | None = None, *,
            vectorize: bool | None = None) -> Outcome:
        """Runs for a batch of parameters in one compiled call: ``batch`` maps names to arrays with a
        leading batch axis, ``theta`` (unbatched, e.g. the parameters being fitted) applies to all.

        vectorize: True runs the members side by side (``jax.vmap``), False one after the other inside
        the same program (``lax.map``); None picks vmap on accelerators and lax.map on the CPU, where
        the batched gathers of the bond arrays make vmap 1.7x slower than lax.map (3 members, plate-impact,
        2 cores).  Under vmap the members share the contact list's rebuild decisions, so its rebuild stays
        a branch (``jax.vmap(forward)`` would turn it into a select that rebuilds at every step).
        With several devices (``mesh``: `make_forward`'s ``devices``, `on`) the batch is split over
        them (`pdjax.devices`), with the same result bit for bit (tests/test_devices.py).
        grad, jacfwd and jit apply to it as to the forward."""
        theta = dict(theta or {})
        clash = sorted(set(theta) & set(batch))
        if clash:
            raise KeyError(f"parameter '{clash[0]}' is given both batched and unbatched")
        if not batch:
            return jax.tree_util.tree_map(lambda x: x[None], self(theta))
        if vectorize is None:
            vectorize = jax.default_backend() != "cpu"
        return _map(self, theta, {k: jnp.asarray(v) for k, v in batch.items()}, bool(vectorize))

    def _map(self, theta, batch, vectorize: bool) -> Outcome:
        local = lambda m, p, v0, th, b: self._local(m, p, v0, th, b, vectorize)
        if self.mesh is None:
            return local(self.model, self.params, self.v0, theta, batch)
        return split_map(local, self.mesh, (self.model, self.params, self.v0, theta), batch)

    def _local(self, model, params, v0, theta, batch, vectorize: bool) -> Outcome:
        """The runs of ``batch`` on one device: side by side (vmap, sharing rebuild decisions) or one
        after the other (lax.map)."""
        full = lambda b: merge(params, {**theta, **b}, self.direction, self.config)
        if vectorize:
            return jax.vmap(lambda b: self._fn_batched(model, full(b), v0), axis_name=BATCH_AXIS)(batch)
        return jax.lax.map(lambda b: self._fn(model, full(b), v0), batch)

    def value(self, key: str):
        """The scene's value of parameter ``key`` (``speed``: the norm of the indenter velocity)."""
        if key == "speed":
            return jnp.linalg.norm(self.params.indenter_velocity)
        return getattr(self.params, key)

    @property
    def history_steps(self) -> np.ndarray:
        """The steps at which `Outcome.energy_history` is taken: every step, 1..steps."""
        return np.arange(1, self.steps + 1)

    def impact_centers(self, k: int) -> np.ndarray:
        """[k, 3] indenter centres (m) at the first ``k`` sub-lattice offsets of `pdjax.impact_points`
        from the lattice column nearest the scene's centre, in the plane across the impact axis."""
        from pdjax import impact_points  # noqa: PLC0415

        g = self.geometry
        return impact_points.centers(np.asarray(self.params.indenter_center, np.float64), g.spacing, g.axis, k)

    @property
    def geometry(self) -> PlateGeometry:
        """What the metrics read of the plate (`PlateGeometry`)."""
        return self._geometry.value

    def full_params(self, theta: Mapping[str, Any]) -> Params:
        """The scene's parameters with ``theta`` put in."""
        return merge(self.params, theta, self.direction, self.config)

    def check(self, out: Outcome) -> Outcome:
        """Raise `ForwardError` if ``out`` (possibly a batch) blew up or overflowed its contact list."""
        if not bool(np.all(np.asarray(out.finite))):
            raise ForwardError("the differentiable run produced NaN or inf: the time step is too large for these "
                               "parameters (see `pdjax run` for the stability limits), or the indenter is too stiff")
        excess, budget = np.asarray(out.energy_excess, np.float64), np.asarray(out.energy_budget, np.float64)
        over = excess - budget - stability.energy_floor(self.model, self.params)
        if np.any(over > 0):  # a blow-up can stay finite for many steps, and its gradient too
            i = np.unravel_index(np.argmax(over), over.shape)
            dt = float(self.params.dt)
            lim = stability.step_limits(self.model, self.params, self.config.indenter) if self.config.bonds else None
            sharp = lim.sharp if lim else None
            where = f" (run {i[0]} of the batch)" if over.ndim else ""
            raise ForwardError(
                f"the differentiable run is unstable{where}: after {self.steps} steps its energy exceeds the "
                f"initial energy plus the indenter's work by {float(excess[i]):.3g} J, more than their sum "
                f"{float(budget[i]):.3g} J; lower run.dt from {dt:.3g} s "
                f"(try {stability.suggested_dt(dt, sharp, lim.indenter_dt if lim else None):.3g} s)"
                + (f"; the bond network's sharp limit is {sharp:.3g} s" if sharp else ""))
        if bool(np.any(np.asarray(out.overflow))):
            raise ForwardError("the contact list overflowed during the run, so some contacts were dropped; call "
                               "forward.sized_for([...]) with the parameters you will use")
        return out

    def replace(self, **changes) -> "Forward":
        """A copy with other settings (config, steps, chunk, remat, temperatures, mesh), recompiled."""
        kw = dict(config=self.config, steps=self.steps, chunk=self.chunk, remat=self.remat,
                  temperatures=self.temperatures, mesh=self.mesh)
        kw.update(changes)
        return _build(self.model, self.params, self.direction, self.v0, self._geometry, **kw)

    def on(self, devices: Sequence[Any] | str | None) -> "Forward":
        """A copy whose `map` splits its batch over ``devices`` (`pdjax.devices.batch_mesh`: a list of
        jax devices, "auto" for all of them, None for one device)."""
        mesh = batch_mesh(devices)
        if mesh is not None and self.config.parallel.nodes is not None:
            raise ValueError("devices: this forward's nodes are split over devices (pdjax.partition.split); a batch "
                             "can be split over devices only for an unsplit simulation")
        return self.replace(mesh=mesh)

    def sized_for(self, thetas: Sequence[Mapping[str, Any]], margin: float = sizing.MARGIN, *,
                  again: bool = False) -> "Forward":
        """A copy whose contact-list capacities hold the runs at every ``theta``, with ``margin`` times
        what they needed.  Each theta runs once through the run core of `pdjax run`
        (`pdjax.runner.Runner`, chunks of the same step), which reallocates a full list by redoing
        only the chunk that overflowed, so sizing costs about one run per theta.  With the scene's
        ``contact.fast = "auto"``, a run whose list rebuilds dominate switches the fast nodes' search
        on there (`pdjax.sizing.fast_if_due`), and the forward then searches them from step 0:
        before the switch every mobile node had a list row, so the rows, cells and partners measured
        then bound those of the fast search, and the fast nodes, not yet debris, had few partners.
        A forward sized for the same thetas and margin already (here or by `settle`) comes back as it
        is, unless ``again`` (its own run overflowed all the same: sized again from its capacities).
        The compiled contact kernel (``run.contact_kernel``) keeps no list: nothing to size, no runs."""
        return forward_sizing.size_for(self, thetas, margin, again=again)

    def settle(self, thetas: Sequence[Mapping[str, Any]], *, every: int = SETTLE_EVERY, window: int = SETTLE_WINDOW,
               cap: int | None = None, earliest: int | Sequence[int] = 0,
               margin: float = sizing.MARGIN) -> tuple["Forward", Settling]:
        """A copy that runs until the hole has settled at every ``theta``, with its contact list sized
        for those runs (what `sized_for` does, from the same runs).

        Each theta runs through the run core of `pdjax run` in chunks of ``every`` steps; after each
        chunk the perforation radius of `pdjax.metrics` (damage >= 1/2 columns, the sharp measure,
        whatever the damage model) is read.  A run has settled at step s when the radius at s is also
        the radius ``window`` chunks later, that radius is not 0, and s >= ``earliest`` (say the steps
        the indenter needs to clear the plate, `hole_steps` with margin 1: no hole is final before);
        it stops there, at s + window * every, or at ``cap`` (default this forward's ``steps``, the
        scene's run.steps unless given).  The copy's ``steps`` is the largest stop: every theta's
        radius is then one that held for ``window`` chunks, and other parameters near these get that
        many steps of slack.  A plate that is not perforated runs to the cap."""
        return settling.settle(self, thetas, every=every, window=window, cap=cap, earliest=earliest, margin=margin)


def _build(model, params, direction, v0, geometry, *, config, steps, chunk, remat, temperatures,
           mesh=None) -> Forward:
    sanity.forward_settings(steps=steps, chunk=chunk, remat=remat)
    g = geometry.value
    metric = smooth_metrics.make_metrics(g.x0, g.spacing, g.thickness, g.axis, temperatures)
    def compiled(cfg):
        return jax.jit(lambda m, p, v: _simulate(m, p, v, config=cfg, steps=steps, chunk=min(chunk, steps),
                                                 remat=remat, metric=metric))

    # a batch under vmap rebuilds its contact lists together: over the devices too, when it is split
    shared = BATCH_AXIS if mesh is None else (BATCH_AXIS, DEVICE_AXIS)
    batched = config.replace(rebuild_axis=shared) if config.contact else config
    return Forward(model=model, params=params, config=config, steps=steps, chunk=min(chunk, steps), remat=remat,
                   direction=direction, v0=v0, temperatures=temperatures, _fn=compiled(config), _geometry=geometry,
                   _fn_batched=compiled(batched), mesh=mesh)


jax.tree_util.register_dataclass(Forward, data_fields=["model", "params", "v0"],
                                 meta_fields=["config", "steps", "chunk", "remat", "direction", "temperatures", "_fn",
                                              "_geometry", "_fn_batched", "sized_key", "mesh"])


def make_forward(sim, *, steps: int | None = None, chunk: int | None = None, remat: str = "nested",
                 damage: str | None = None, alpha: bool | None = None, gradient: str = "full",
                 temperatures: smooth_metrics.Temperatures | None = None,
                 devices: Sequence[Any] | str | None = "auto", deflection: bool = False) -> Forward:
    """The simulation ``sim`` (from `pdjax.setup`) as a pure function of its parameters.

    steps: number of time steps (default the scene's run.steps); chunk: steps per checkpointed chunk
    (default about sqrt(steps), which balances the chunk states kept against those recomputed);
    remat: 'nested' (default), 'chunk' (chunks only: faster gradients, more memory) or 'none';
    damage: 'smooth' or 'sharp' (default the scene's damage.model); alpha: compile the s0 history of
    Eq. 8 in, so that alpha can vary (default: only when the scene's alpha is nonzero, since with
    alpha = 0 it costs a soft minimum per node and step for nothing); gradient: 'full' (the exact
    derivative of the smooth model) or 'frozen' (breaking differentiated at a frozen stretch history,
    bounded over long horizons, see the module doc); temperatures: of the smooth metrics (default the
    scene's [metrics] temperatures); devices: what `Forward.map` splits its batch over
    (`pdjax.devices`: "auto", every device of jax.devices(), when there are several; None: one);
    deflection: follow every node's deflection at every step, for the outcome's peak and permanent
    deflections (off by default: a calibration to radii carries nothing for them).
    SceneError (a ValueError) when JAX is in 32-bit mode and the scene runs float64 or has contact
    (`pdjax.enable_x64`)."""
    scene = sim.scene
    damage = scene.damage.model if damage is None else damage
    sanity.forward_errors(scene, contact=sim.config.contact, damage=damage, gradient=gradient)
    steps = scene.run.steps if steps is None else steps
    chunk = max(1, int(round(math.sqrt(steps)))) if chunk is None else chunk
    history = sim.config.s0_history if alpha is None else bool(alpha) and sim.config.breakage
    config = sim.config.replace(damage=damage, s0_history=history, damage_gradient=gradient,
                                deflection_axis=int(scene.impact_axis) if deflection else None)
    vel = np.asarray(sim.params.indenter_velocity, np.float64)
    speed = float(np.linalg.norm(vel))
    direction = tuple(float(d) for d in (vel / speed if speed > 0 else np.zeros(3)))
    v0 = sim.initial_velocities
    temperatures = smooth_metrics.Temperatures(**{k: getattr(scene.metrics, f"{k}_temperature") for k in
                                                  smooth_metrics.Temperatures._fields}) if temperatures is None else temperatures
    geometry = _Host(PlateGeometry(sim.reference_positions, float(sim.model.spacing), float(scene.thickness),
                                   int(scene.impact_axis)))
    mesh = batch_mesh(devices)
    if sim.config.parallel.nodes is not None:  # the devices hold this plate's nodes already (pdjax.partition.split)
        if mesh is not None and not isinstance(devices, str):
            raise ValueError("devices: this simulation's nodes are split over devices (pdjax.partition.split), so a "
                             "batch cannot be split over them too; pass devices=None, or split the batch of the "
                             "unsplit simulation instead")
        mesh = None
    return _build(sim.model, sim.params, direction, v0, geometry, config=config, steps=steps, chunk=chunk,
                  remat=remat, temperatures=temperatures, mesh=mesh)
