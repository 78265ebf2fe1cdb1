"""One plate over several devices: its nodes split along the node axis of a one-dimensional mesh.

    sim = pdjax.setup(pdjax.load_scene("plate-impact"))
    split = partition.split(sim, jax.devices()[:2])      # or "auto": every device
    pdjax.run(split)                                     # the same run, its nodes on two devices
    fwd = make_forward(split)                            # the pure forward too, gradients included

The lattice orders nodes x fastest, z slowest (LAMMPS's create_atoms), so equal blocks of the node
axis are slabs of the body across z: for the plates of pdjax, cuts across the plate.  Every per-node
array of the model and the state is split along that axis (`model_specs`, `state_specs`); the rest
(per-slot bond data of a lattice, the contact list's rows and sorted cell keys, scalars) is
replicated.  XLA's SPMD partitioner inserts the communication a step needs: bond gathers read
partners across the cut, so the positions and s0 are all-gathered (4 values per node a step), and
the contact list's rebuild test is all-reduced.  Each node's sums run along its own row in the same
order as on one device, so a split run reproduces the single-device trajectory bit for bit
(tests/test_partition.py); only sums to scalars (energies, the indenter's force) change order.
studies/devices/plate_devices.py measures what the split costs, and a halo exchange against it.

The node count is padded to a multiple of the device count with inert nodes: no bonds, no volume
(so they exert no contact force and add nothing to any sum), clamped (no force moves them), placed
apart beyond the body.  Outputs (`pdjax.simulation.run`'s frames, `pdjax.forward.Outcome`, the
observers) hold the real nodes only.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from pdjax.bonds import Family
from pdjax.model import Model, State

NODE_AXIS = "pdjax_nodes"  # the mesh axis a plate's nodes are split over


@dataclass(frozen=True)
class NodeSplit:
    """Static description of a split plate (`pdjax.model.Config.nodes`): the ``mesh``, the ``n``
    real nodes and the ``total`` after padding (a multiple of the device count)."""

    mesh: Mesh
    n: int
    total: int

    @property
    def devices(self) -> int:
        return int(self.mesh.size)

    def sharding(self, spec: P) -> NamedSharding:
        return NamedSharding(self.mesh, spec)

    def place(self, tree, specs):
        """``tree`` put on the mesh, leaf by leaf, with the PartitionSpecs ``specs`` (same structure)."""
        return jax.tree.map(lambda a, s: None if a is None else jax.device_put(a, self.sharding(s)), tree, specs,
                            is_leaf=lambda x: x is None)

    def constrain(self, tree, specs):
        """The same placement as a constraint inside a traced program (`jax.lax.with_sharding_constraint`):
        a step's output keeps its input's layout, so a chunk compiles once."""
        return jax.tree.map(lambda a, s: None if a is None else jax.lax.with_sharding_constraint(a, self.sharding(s)),
                            tree, specs, is_leaf=lambda x: x is None)

    def real(self, a, axis: int = -1):
        """``a`` without the padding nodes along ``axis`` (its node axis)."""
        if self.total == self.n:
            return a
        return jax.lax.slice_in_dim(a, 0, self.n, axis=axis)


def node_mesh(devices: Sequence[Any] | str | None = "auto") -> Mesh | None:
    """The one-dimensional mesh of ``devices`` over `NODE_AXIS`; None for one device.  ``"auto"``:
    every device of `jax.devices()`."""
    from pdjax.devices import batch_mesh  # noqa: PLC0415  (the same checks of the device list)

    mesh = batch_mesh(devices)
    return None if mesh is None else Mesh(mesh.devices, (NODE_AXIS,))


def model_specs(model: Model, total: int) -> Model:
    """PartitionSpecs of a padded model's arrays: x0 [3, N], volume, free, types [N], the family's
    [N, M] and [3, N, M] fields along N; [1, M] lattice fields and the pair tables replicated."""
    def along(name, a):
        if a is None:
            return None
        if name == "xi":
            return P(None, NODE_AXIS, None) if np.shape(a)[1] == total else P()
        return P(NODE_AXIS, None) if np.shape(a)[0] == total else P()

    fam_specs = Family(*[along(k, a) for k, a in zip(Family._fields, model.family)])
    return dataclasses.replace(model, x0=P(None, NODE_AXIS), volume=P(NODE_AXIS), family=fam_specs,
                               free=P(NODE_AXIS), types=None if model.types is None else P(NODE_AXIS),
                               contact_horizon=None if model.contact_horizon is None else P())


def state_specs(state: State) -> State:
    """PartitionSpecs of a state: u, v, f [3, N], the bonds [N, M], s0 [N] and the contact list's
    reference positions and fast-node flags along N; its rows, sorted cell keys and scalars replicated
    (every device searches the whole grid for the rows it is given)."""
    node2, node1, rows = P(None, NODE_AXIS), P(NODE_AXIS), P(NODE_AXIS, None)
    clist = state.contact
    if clist is not None:
        clist = jax.tree.map(lambda _: P(), clist)._replace(x_ref=node2, is_fast=node1)
    bonds = state.bonds
    if bonds is not None:  # each breakage state: bond arrays [N, M] and s0 [N]
        bonds = jax.tree.map(lambda a: rows if a.ndim == 2 else node1, bonds)
    followed = None if state.deflection is None else jax.tree.map(lambda _: node1, state.deflection)
    return State(step=P(), u=node2, v=node2, f=node2, bonds=bonds, contact=clist, indenter_force=P(),
                 indenter_work=P(), deflection=followed)


def place_state(state: State, nodes: NodeSplit | None) -> State:
    """``state`` put on ``nodes``'s mesh in its layout (nothing without a split): for states made
    outside the compiled step, such as a contact list rebuilt between chunks."""
    if nodes is None:
        return state
    return nodes.place(state, state_specs(state))


def constrain_state(state: State, nodes: NodeSplit | None) -> State:
    """``state`` with its layout fixed over ``nodes``'s mesh (nothing without a split)."""
    if nodes is None:
        return state
    return nodes.constrain(state, state_specs(state))


def pad_model(model: Model, total: int) -> Model:
    """``model`` with inert nodes appended up to ``total``: no bonds (their slots point at themselves,
    mask False), zero volume, clamped (free 0), each 10 horizons from the next, beyond the body along x."""
    n = model.n
    k = total - n
    if k < 0:
        raise ValueError(f"total = {total}: below the model's {n} nodes")
    if k == 0:
        return model
    x0 = np.asarray(model.x0)
    lo, hi = x0.min(axis=1), x0.max(axis=1)
    gap = 10.0 * model.horizon
    extra = np.repeat((hi + gap)[:, None], k, axis=1)
    extra[0] += (hi[0] - lo[0]) + gap * np.arange(k)

    def grow(a, axis: int, fill=None):
        a = np.asarray(a)
        if a.shape[axis] != n:  # per-slot lattice data [1, M]: shared by every row
            return a
        shape = list(a.shape)
        shape[axis] = k
        tail = (np.full(shape, fill, a.dtype) if fill is not None
                else np.broadcast_to(np.take(a, [0], axis=axis), shape))  # row 0's lengths: finite, unused
        return np.concatenate([a, tail], axis=axis)

    fam = model.family
    own = np.arange(n, total, dtype=np.asarray(fam.nbr).dtype)
    fields = {}
    for name, a in zip(Family._fields, fam):
        if a is None:
            fields[name] = None
        elif name == "nbr":
            fields[name] = np.concatenate([np.asarray(a), np.repeat(own[:, None], a.shape[1], axis=1)])
        elif name == "mask":
            fields[name] = grow(a, 0, False)
        else:
            fields[name] = grow(a, 1 if name == "xi" else 0)
    return Model(x0=jnp.asarray(np.concatenate([x0, extra], axis=1), model.x0.dtype),
                 volume=jnp.asarray(grow(model.volume, 0, 0.0)),
                 family=Family(**{key: None if v is None else jnp.asarray(v) for key, v in fields.items()}),
                 free=jnp.asarray(grow(model.free, 0, 0.0)), spacing=model.spacing, horizon=model.horizon,
                 types=None if model.types is None else jnp.asarray(grow(model.types, 0, 1)),
                 contact_horizon=model.contact_horizon, type_slots=model.type_slots)


def split(sim, devices: Sequence[Any] | str | None = "auto"):
    """``sim`` (a `pdjax.simulation.Simulation`) with its nodes split over ``devices`` (a list of jax
    devices, "auto" for every device, None or one device: ``sim`` itself).  Host-side data (``x0``,
    ``clamped``, ``v0``, the scene) keep the real nodes; the model is padded and placed on the mesh,
    and the config carries the split (`NodeSplit`); drivers pad the initial velocities (`pad_velocity`)."""
    mesh = node_mesh(devices)
    if mesh is None:
        return sim
    if sim.config.parallel.nodes is not None:
        raise ValueError("this simulation is split over devices already; split the one from pdjax.setup")
    if sim.config.parallel.rebuild_axis is not None:
        raise ValueError("a split plate runs one simulation at a time: batches are split over devices by "
                         "make_forward(sim, devices=...) instead")
    n = sim.n_nodes
    total = -(-n // mesh.size) * mesh.size
    nodes = NodeSplit(mesh=mesh, n=n, total=total)
    padded = pad_model(sim.model, total)
    model = nodes.place(padded, model_specs(padded, total))
    # the padding nodes are clamped: a term that reached them (debris, a plane indenter) moves nothing
    # the compiled kernels run on one device: a split plate takes the JAX kernels, which XLA partitions
    config = sim.config.replace(nodes=nodes, clamp=sim.config.clamp or total > n, bond_kernel="jax",
                                contact_kernel="jax")
    return dataclasses.replace(sim, model=model, config=config)


def pad_velocity(v0, nodes: NodeSplit | None):
    """Initial velocities [3, n] (or None) as a split run takes them: padded with rest, placed."""
    if v0 is None or nodes is None:
        return v0
    v0 = jnp.asarray(v0)
    if v0.shape[1] < nodes.total:
        v0 = jnp.concatenate([v0, jnp.zeros((3, nodes.total - v0.shape[1]), v0.dtype)], axis=1)
    return jax.device_put(v0, nodes.sharding(P(None, NODE_AXIS)))
