"""A disabled force term is absent from the traced step, not multiplied by zero.

The step of `integrator.make_step(config)` is traced with jax.make_jaxpr for a configuration with every
term on and for the same configuration with one term off.  Checks:
- the parameters only the disabled term reads are no longer inputs of any operation (followed into
  nested jaxprs), and the State field it carries is None;
- a primitive characteristic of the term disappears or its count drops.
"""

import collections

import jax
import numpy as np
import pytest

import pdjax
from pdjax import integrator
from pdjax.model import Params
from pdjax.scene import scene_from_dict
from pdjax.terms.smooth_breakage import SmoothBonds

A = 5e-4


@pytest.fixture(scope="module")
def sim():
    raw = {"material": {"density": 2700.0, "micromodulus": 7.8092e22, "horizon": 3.0001 * A, "s00": 0.002,
                        "alpha": 0.25},
           "lattice": {"spacing": A},
           "target": {"shape": "block", "bounds": [0, 4 * A, 0, 3 * A, 0, 5 * A]},
           "indenter": {"radius": 1e-3, "stiffness": 1e19, "center": [0.0, 0.01, 0.0], "velocity": [0.0, -100.0, 0.0]},
           "run": {"dt": 5e-8, "steps": 4, "bond_kernel": "jax", "contact_kernel": "jax"}}  # compiled: test_compiled_*
    s = pdjax.setup(scene_from_dict(raw))
    c = s.config
    assert c.bonds and c.breakage and c.s0_history and c.contact and c.indenter
    return s


def _eqns(jaxpr):
    for e in jaxpr.eqns:
        yield e
        for v in e.params.values():
            for sub in v if isinstance(v, (list, tuple)) else [v]:
                j = getattr(sub, "jaxpr", sub)
                if hasattr(j, "eqns"):
                    yield from _eqns(j)


def _inner(p):
    return getattr(p, "jaxpr", p)


def _used(jaxpr, var) -> bool:
    """Whether ``var`` (an input of ``jaxpr``) feeds any operation, looking inside call-like primitives."""
    for e in jaxpr.eqns:
        hits = [k for k, v in enumerate(e.invars) if v is var]
        if not hits:
            continue
        subs = None
        key = "jaxpr" if "jaxpr" in e.params else "call_jaxpr"  # call_jaxpr: a custom_jvp's body
        if key in e.params and hasattr(_inner(e.params[key]), "invars"):
            inner = _inner(e.params[key])
            if len(inner.invars) == len(e.invars):
                subs = [(inner, inner.invars[k]) for k in hits]
        elif "branches" in e.params and 0 not in hits:
            subs = [(_inner(b), _inner(b).invars[k - 1]) for b in e.params["branches"] for k in hits]
        if subs is None or any(_used(j, v) for j, v in subs):
            return True
    return False


def _trace(sim, kernel="jax", **off):
    cfg = sim.config.replace(bond_kernel=kernel, contact_kernel=kernel, **off)
    state = integrator.initial_state(sim.model, cfg, sim.params)
    closed = jax.make_jaxpr(integrator.make_step(cfg))(state, sim.model, sim.params)
    jaxpr = closed.jaxpr
    params_in = dict(zip(Params._fields, jaxpr.invars[-len(Params._fields):]))
    used = {k: _used(jaxpr, v) for k, v in params_in.items()}
    eqns = list(_eqns(jaxpr))
    count = collections.Counter(e.primitive.name for e in eqns)
    return state, used, count, eqns


def _nm_outputs(eqns, prim, shape):
    return sum(1 for e in eqns if e.primitive.name == prim and any(getattr(o.aval, "shape", None) == shape for o in e.outvars))


def test_all_on_reads_every_parameter(sim):
    state, used, count, _ = _trace(sim)
    # the smooth damage width is the one parameter the (default) sharp model does not read
    assert not used["damage_width"]
    assert all(v for k, v in used.items() if k != "damage_width"), used
    n, m = sim.model.family.nbr.shape
    assert state.contact is not None and np.shape(state.contact.x_ref) == (3, n)  # the list, over every node
    assert state.bonds.intact.shape == (n, m) and state.bonds.s0.shape == (n,)
    state, used, _, _ = _trace(sim, damage="smooth")
    assert all(used.values()), used
    assert isinstance(state.bonds, SmoothBonds) and state.bonds.history.shape == (n, m)


def test_contact_off(sim):
    _, _, on, _ = _trace(sim)
    state, used, off, _ = _trace(sim, contact=False)
    assert state.contact is None
    # the cell list sorts node keys and rebuilds under lax.cond; without contact neither is traced
    assert on["sort"] + on["cond"] >= 1
    assert off["sort"] == 0 and off["cond"] == 0
    assert sum(off.values()) < sum(on.values())


def test_indenter_off(sim):
    _, used_on, on, _ = _trace(sim, contact=False)
    state, used, off, _ = _trace(sim, contact=False, indenter=False)
    for k in ("indenter_center", "indenter_radius", "indenter_stiffness"):
        assert used_on[k] and not used[k], k
    # the distance to the centre is the sqrt that goes (the float64 bond lengths take one more)
    assert on["sqrt"] == off["sqrt"] + 1
    assert sum(off.values()) < sum(on.values())
    np.testing.assert_array_equal(np.asarray(state.indenter_force), 0.0)


def test_indenter_off_does_not_read_its_velocity(sim):
    _, used, _, _ = _trace(sim, contact=False, indenter=False)
    assert not used["indenter_velocity"]


def test_breakage_off(sim):
    n, m = sim.model.family.nbr.shape
    _, used_on, on, eq_on = _trace(sim, contact=False, indenter=False)
    state, used, off, eq_off = _trace(sim, contact=False, indenter=False, breakage=False, s0_history=False)
    assert state.bonds is None
    assert used_on["s00"] and not used["s00"] and not used["alpha"]
    # the break test s > crit is a `gt` on [N, M] that goes (the float64 bond length keeps its r2 > 0)
    assert _nm_outputs(eq_on, "gt", (n, m)) >= 1
    assert _nm_outputs(eq_off, "gt", (n, m)) == _nm_outputs(eq_on, "gt", (n, m)) - 1
    assert sum(off.values()) < sum(on.values())


def test_s0_history_off(sim):
    n, m = sim.model.family.nbr.shape
    _, used_on, on, eq_on = _trace(sim, contact=False, indenter=False)
    state, used, off, eq_off = _trace(sim, contact=False, indenter=False, s0_history=False)
    assert state.bonds.s0 is None and state.bonds.intact.shape == (n, m)
    assert used_on["alpha"] and not used["alpha"] and used["s00"]
    # s0[nbr] (a gather producing [N, M]) and the row maximum of s00 - alpha s (Eq. 8) are gone
    assert _nm_outputs(eq_off, "gather", (n, m)) == _nm_outputs(eq_on, "gather", (n, m)) - 1
    assert off["reduce_max"] == on["reduce_max"] - 1
    assert sum(off.values()) < sum(on.values())


def test_alpha_zero_scene_has_no_s0_history():
    raw = {"material": {"density": 2700.0, "micromodulus": 7.8092e22, "horizon": 3.0001 * A, "s00": 0.002},
           "lattice": {"spacing": A}, "target": {"shape": "block", "bounds": [0, 3 * A] * 3},
           "run": {"dt": 5e-8, "steps": 4}, "terms": {"contact": False}}
    sim = pdjax.setup(scene_from_dict(raw))
    assert sim.config.breakage and not sim.config.s0_history
    state = integrator.initial_state(sim.model, sim.config, sim.params)
    assert state.bonds.s0 is None and state.contact is None


def _ffi_targets(eqns) -> list:
    return sorted(e.params["target_name"] for e in eqns if e.primitive.name == "ffi_call")


def _kernel_attributes(eqns) -> dict:
    (call,) = [e for e in eqns if e.primitive.name == "ffi_call" and "bond_family" in e.params["target_name"]]
    return dict(call.params["attributes"])


@pytest.mark.skipif(not pdjax.native.available(), reason="compiled kernel not built")
def test_compiled_kernel_reads_what_the_variant_needs(sim):
    """The compiled kernel's variant is a static choice (a template instantiation picked by the call's
    attributes): a term that is off is not computed, and its parameters are not inputs."""
    state, used, _, eqns = _trace(sim, "compiled")
    assert _kernel_attributes(eqns) == {"absolute": 1, "mode": 1, "contact": 1, "history": 1, "first_break": 2}
    assert not used["damage_width"] and all(v for k, v in used.items() if k != "damage_width"), used
    state, used, _, eqns = _trace(sim, "compiled", damage="smooth")
    assert _kernel_attributes(eqns)["mode"] == 2 and all(used.values()), used
    state, used, _, eqns = _trace(sim, "compiled", s0_history=False)
    assert _kernel_attributes(eqns)["history"] == 0 and not used["alpha"] and used["s00"]
    assert state.bonds.s0 is None
    state, used, _, eqns = _trace(sim, "compiled", breakage=False, s0_history=False)
    assert _kernel_attributes(eqns)["mode"] == 0 and not used["s00"] and not used["alpha"]
    assert state.bonds is None
    state, used, count, eqns = _trace(sim, "compiled", contact=False)
    assert _kernel_attributes(eqns)["contact"] == 0 and state.contact is None
    assert count["sort"] == 0 and count["cond"] == 0


@pytest.mark.skipif(not pdjax.native.available(), reason="compiled kernel not built")
def test_compiled_contact_is_one_call_and_no_list(sim):
    """With the compiled contact kernel the step has no Verlet list (no sort, no rebuild branch), one
    search call per force call, and none at all without contact."""
    _, _, count, eqns = _trace(sim, "compiled")
    assert _ffi_targets(eqns) == ["pdjax_bond_family_f64", "pdjax_contact_f64"]
    assert count["sort"] == 0 and count["cond"] == 0
    _, _, count, eqns = _trace(sim, "compiled", contact=False)
    assert _ffi_targets(eqns) == ["pdjax_bond_family_f64"]
