import math

import jax
import numpy as np
import pytest
from conftest import fusion_emitters

import wetjax as wj
from wetjax.sim import advance as engine
from wetjax.sim import neighbors


def gas_scene(box, **kw):
    return wj.Scene(box, repulsion="hertz", **kw)


def test_dry_nve_energy_conservation(gas):
    particles, box = gas
    particles = wj.configurations.thermal_velocities(particles, 0.5, seed=1)
    scene = gas_scene(box)
    drifts = []
    for dt in (2e-3, 1e-3):
        params = wj.Params(dt=dt)
        s = wj.initial_state(scene, particles, params)
        record = wj.Record(("total_energy",), every=int(0.1 / dt))
        e = wj.run(scene, s, params, int(2.0 / dt), record)["total_energy"]
        drifts.append(np.max(np.abs(e - e[0])) / e[0])
    assert drifts[1] < 1e-4
    assert drifts[1] < drifts[0]


def test_momentum_conservation_periodic_wet(gas):
    particles, box = gas
    particles = wj.configurations.thermal_velocities(particles, 0.5, seed=2)
    scene = gas_scene(box, bridges="minimal", damping=True)
    params = wj.Params(dt=1e-3)
    s = wj.initial_state(scene, particles, params)
    p0 = np.sum(np.asarray(s.mass)[:, None] * np.asarray(s.velocity), 0)
    res = wj.run(scene, s, params, 2000)
    p1 = np.sum(np.asarray(res.state.mass)[:, None] * np.asarray(res.state.velocity), 0)
    np.testing.assert_allclose(p1, p0, atol=1e-11)
    assert int(res.state.books.bridges_formed) > 0


def test_determinism(gas):
    particles, box = gas
    scene = gas_scene(box, bridges="minimal")
    params = wj.Params(dt=1e-3)
    a = wj.run(scene, wj.initial_state(scene, particles, params), params, 500).state
    b = wj.run(scene, wj.initial_state(scene, particles, params), params, 500).state
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))


def small_pile():
    particles, channel = wj.configurations.regular_pile(1, per_layer=4)
    scene = wj.Scene(channel, bridges="minimal", body_forces=("gravity",))
    return particles, scene


PILE_RECORD = wj.Record(("center_of_mass", "bridges"), every=500)


def test_vmap_equals_sequential():
    particles, scene = small_pile()
    tilts = np.radians([40.0, 60.0, 80.0])
    gravity = np.array([0.5, 2.0, 3.0])
    batch = wj.Params(dt=5e-4, gravity=gravity, tilt=tilts, rupture_separation=0.01)
    states = wj.initial_states(scene, particles, batch)
    res = wj.run(scene, states, batch, 1500, PILE_RECORD)
    for b in range(3):
        single = wj.Params(
            dt=5e-4, gravity=float(gravity[b]), tilt=float(tilts[b]), rupture_separation=0.01
        )
        one = wj.run(
            scene, wj.initial_state(scene, particles, single), single, 1500, PILE_RECORD
        )
        np.testing.assert_allclose(res.state.position[b], one.state.position, rtol=0, atol=1e-10)
        np.testing.assert_array_equal(res["bridges"][b], one["bridges"])
    # the batch really differs: the steepest, heaviest pile has lost bridges
    assert res["bridges"][2, -1] < res["bridges"][0, -1]


def test_vmap_over_seeds():
    configs = [wj.configurations.random_box(30, 0.4, seed=k)[0] for k in range(3)]
    box = wj.configurations.random_box(30, 0.4, seed=0)[1]
    configs = [wj.configurations.thermal_velocities(c, 0.2, seed=k) for k, c in enumerate(configs)]
    scene = gas_scene(box, bridges="minimal")
    params = wj.Params(dt=1e-3)
    record = wj.Record(("kinetic_energy",), every=200)
    res = wj.run(scene, wj.initial_states(scene, configs, params), params, 400, record)
    for k, c in enumerate(configs):
        one = wj.run(scene, wj.initial_state(scene, c, params), params, 400, record)
        np.testing.assert_allclose(res["kinetic_energy"][k], one["kinetic_energy"], rtol=1e-10)


def test_neighbor_overflow_is_repaired(gas):
    from jax_md import dataclasses

    particles, box = gas
    particles = wj.configurations.thermal_velocities(particles, 0.5, seed=5)
    scene = gas_scene(box, bridges="minimal")
    params = wj.Params(dt=1e-3)
    good = wj.initial_state(scene, particles, params)
    # a list with room for 2 neighbours a disk, and a rebuild forced at the first step
    tiny = dataclasses.replace(good.neighbors, idx=good.neighbors.idx[:, :2], max_occupancy=2)
    starved = good.replace(
        neighbors=tiny,
        bridges=good.bridges[:, :2],
        reference_position=good.position + 1.0,
    )
    repaired = wj.run(scene, starved, params, 300, chunk_steps=100)
    assert repaired.state.neighbors.max_occupancy > 2
    assert not bool(neighbors.overflowed(repaired.state.neighbors))
    assert int(repaired.state.step) == 300
    reference = wj.run(scene, good, params, 300, chunk_steps=100)
    np.testing.assert_allclose(repaired.state.position, reference.state.position, atol=1e-9)


def _assert_slots_match(state):
    fresh = neighbors.slots(state.radius, state.mobile, state.neighbors.idx)
    for name, a, b in zip(fresh._fields, state.slots, fresh, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)


def test_slot_constants_follow_the_list_radii_and_mobility(gas, tmp_path):
    particles, box = gas
    particles = wj.configurations.thermal_velocities(particles, 0.5, seed=6)
    scene = gas_scene(box, bridges="minimal")
    params = wj.Params(dt=1e-3)
    s = wj.initial_state(scene, particles, params)
    res = wj.run(scene, s, params, 400)
    assert int(res.state.books.rebuilds) > 0  # slots were rebuilt inside the compiled step
    _assert_slots_match(res.state)
    # changing radii or mobility by replace refreshes them
    frozen = res.state.replace(mobile=np.zeros_like(res.state.mobile))
    _assert_slots_match(frozen)
    assert np.any(np.asarray(res.state.slots.pairable))
    assert not np.any(np.asarray(frozen.slots.pairable))  # two immobile disks never interact
    grown = res.state.replace(radius=res.state.radius * 1.01)
    _assert_slots_match(grown)
    # a checkpoint recomputes them
    wj.checkpoint.save(str(tmp_path / "c.npz"), res.state)
    _assert_slots_match(wj.checkpoint.load(str(tmp_path / "c.npz"), scene))


@fusion_emitters
def test_fast_loops_equal_the_per_step_rebuild_decision(gas):
    """The runner's fast path (rebuilds between while-loop segments, slot-major bridges carried)
    against a scan of the plain step with its per-step rebuild ``cond``: the same steps."""
    particles, box = gas
    particles = wj.configurations.thermal_velocities(particles, 1.0, seed=7)
    scene = gas_scene(box, bridges="minimal", damping=True)
    params = wj.Params(dt=1e-3)
    s = wj.initial_state(scene, particles, params)
    n = 600
    fast = jax.jit(lambda st: engine.make_unchecked_steps(scene)(st, params, n))(s)
    step = engine.make_step(scene, checked=False)
    plain = jax.jit(lambda st: jax.lax.scan(lambda c, _: (step(c, params), None), st, None,
                                            length=n)[0])(s)
    assert int(fast.books.rebuilds) == int(plain.books.rebuilds) > 1
    assert int(fast.books.bridges_formed) == int(plain.books.bridges_formed) > 0
    np.testing.assert_array_equal(np.asarray(fast.bridges), np.asarray(plain.bridges))
    np.testing.assert_array_equal(np.asarray(fast.derivatives), np.asarray(plain.derivatives))
    assert float(fast.time) == float(plain.time) and int(fast.step) == int(plain.step) == n


def test_instability_stops_with_step_time_and_last_good_state(gas):
    particles, box = gas
    particles = wj.configurations.thermal_velocities(particles, 1.0, seed=6)
    scene = gas_scene(box)
    params = wj.Params(dt=0.5)  # far beyond the guard: refused ...
    with pytest.raises(wj.UnstableTimeStepError) as err:
        wj.initial_state(scene, particles, params)
    assert err.value.safe_dt < 0.5
    # ... and when forced, the run stops at the first non-finite step
    s = wj.initial_state(scene, particles, params, check_dt=False)
    with pytest.raises(wj.UnstableRunError) as err:
        wj.run(scene, s, params, 2000, chunk_steps=500)
    e = err.value
    last = e.last_good_state
    assert np.all(np.isfinite(np.asarray(last.derivatives)))
    assert int(last.step) == e.step
    assert e.time == pytest.approx(float(last.time))
    assert 0 <= e.step < 2000
    # the runner's blocks of unchecked steps find the same bad step as checking every step
    step = jax.jit(engine.make_step(scene))
    t = s
    for _ in range(e.step + 2):
        t = step(t, params)
    assert int(t.failed_step) == e.step
    np.testing.assert_array_equal(np.asarray(t.derivatives), np.asarray(last.derivatives))


def test_pure_run_locates_an_instability_to_its_block(gas):
    particles, box = gas
    particles = wj.configurations.thermal_velocities(particles, 1.0, seed=6)
    scene = gas_scene(box)
    params = wj.Params(dt=0.5)
    s = wj.initial_state(scene, particles, params, check_dt=False)
    with pytest.raises(wj.UnstableRunError) as err:
        wj.run(scene, s, params, 2000, chunk_steps=500)
    exact = err.value.step
    final, _ = jax.jit(lambda st: wj.simulate(scene, st, params, 2000, wj.Record(every=500)))(s)
    with pytest.raises(wj.UnstableRunError):
        wj.check_run(final)
    block = int(final.failed_step)
    assert block <= exact < block + engine.BLOCK_STEPS
    # frozen at the start of that block: finite, and the state the exact run had there
    assert int(final.step) == block
    assert np.all(np.isfinite(np.asarray(final.derivatives)))
    before = wj.run(scene, s, params, block, chunk_steps=block).state if block else s
    np.testing.assert_allclose(np.asarray(final.derivatives), np.asarray(before.derivatives),
                               rtol=1e-9, atol=1e-12)


def _trace_calls(monkeypatch, target, name):
    calls = []
    original = getattr(target, name)

    def spy(*args, **kwargs):
        calls.append(name)
        return original(*args, **kwargs)

    monkeypatch.setattr(target, name, spy)
    return calls


def test_scene_compiles_only_what_it_needs(monkeypatch, gas):
    particles, box = gas
    params = wj.Params(dt=1e-3)
    dry = gas_scene(box)
    wet = gas_scene(box, bridges="minimal")
    s_dry = wj.initial_state(dry, particles, params)
    s_wet = wj.initial_state(wet, particles, params)
    assert s_dry.bridges is None and s_dry.ruptures_per_disk is None
    assert s_wet.bridges is not None
    mask_calls = _trace_calls(monkeypatch, wj.bridges, "update_mask")
    remap_calls = _trace_calls(monkeypatch, wj.bridges, "remap")
    wall_calls = _trace_calls(monkeypatch, wj.Channel, "wall_force")
    jaxpr_dry = str(jax.make_jaxpr(engine.make_step(dry))(s_dry, params))
    assert mask_calls == [] and remap_calls == [] and wall_calls == []
    jaxpr_wet = str(jax.make_jaxpr(engine.make_step(wet))(s_wet, params))
    assert mask_calls and remap_calls and wall_calls == []
    assert len(jaxpr_dry) < len(jaxpr_wet)
    # a channel with a top wall does trace the wall
    pile, channel = wj.configurations.regular_pile(1, per_layer=4, top_wall=5.0)
    walled = wj.Scene(channel, body_forces="gravity")
    s_wall = wj.initial_state(walled, pile, params.replace(gravity=1.0, dt=5e-4))
    jax.make_jaxpr(engine.make_step(walled))(s_wall, params)
    assert wall_calls
    # no stress or energy evaluated in a step that records nothing
    stress_calls = _trace_calls(monkeypatch, wj.observables, "_static_stress_per_disk")
    wj.run(dry, s_dry, params, 10)
    assert stress_calls == []


def test_top_wall_reflects():
    pile, channel = wj.configurations.regular_pile(1, per_layer=4, top_wall=3.0)
    v = np.zeros_like(pile.position)
    v[np.asarray(pile.mobile), 1] = 2.0
    scene = wj.Scene(channel, repulsion="hertz")
    params = wj.Params(dt=2e-4)
    s = wj.initial_state(scene, pile._replace(velocity=v), params)
    res = wj.run(scene, s, params, 5000, wj.Record(("total_energy", "position"), every=100))
    y = res["position"][:, np.asarray(pile.mobile), 1]
    assert y.max() < 3.0 and y.max() > 2.3  # touched the wall and came back
    e = res["total_energy"]
    assert np.max(np.abs(e - e[0])) / e[0] < 1e-4


def test_energy_books_with_drag_gravity_and_bridges():
    particles, scene = small_pile()
    scene = scene.with_(drag=True)
    residuals = []
    for dt in (2e-4, 1e-4):
        params = wj.Params(
            dt=dt, gravity=3.0, tilt=math.radians(70), drag=0.1, rupture_separation=0.02
        )
        s = wj.initial_state(scene, particles, params)
        e0 = float(wj.observables.total_energy(scene, s, params))
        res = wj.run(scene, s, params, int(3.0 / dt),
                     wj.Record(("total_energy",), every=int(0.5 / dt)))
        b = res.state.books
        assert int(b.bridges_ruptured) > 0 and float(b.injected) > 0 and float(b.drag) > 0
        assert float(b.rupture) == pytest.approx(0.02 * int(b.bridges_ruptured), rel=1e-12)
        stored = float(res["total_energy"][-1]) - e0
        residuals.append(abs(stored - (float(b.injected) - float(b.dissipated))))
        assert residuals[-1] < 1e-2 * float(b.injected)
    assert residuals[1] < residuals[0]


@pytest.mark.parametrize("bridges", [None, "minimal"])
def test_initial_derivatives_do_not_depend_on_the_disk_order(bridges):
    # Disk 0's empty neighbour slots once paired it with itself (r = 0): the distance's second
    # derivative is infinite there, 0 * inf = NaN in the nested forward-mode derivatives, and the
    # NaN was cleaned to zero, so disk 0 alone started with b = c = 0.
    particles, box = wj.configurations.random_box(40, 0.45, seed=1)
    squeeze = 0.9  # overlaps: nonzero b and c at t = 0
    particles = wj.configurations.thermal_velocities(
        particles._replace(position=particles.position * squeeze), 0.2, seed=2)
    scene = gas_scene(wj.PeriodicBox(box.width * squeeze, box.height * squeeze), bridges=bridges)
    params = wj.Params(dt=1e-4)
    first = wj.initial_state(scene, particles, params)
    snap = np.asarray(first.derivatives)[4]
    busiest = int(np.argmax(np.sum(snap * snap, -1)))
    assert np.sum(snap[busiest] ** 2) > 0
    # put that disk first (and reverse the others)
    order = np.r_[busiest, np.delete(np.arange(40), busiest)[::-1]]
    permuted = particles._replace(**{f: np.asarray(getattr(particles, f))[order]
                                     for f in ("position", "radius", "species", "mobile",
                                               "velocity")})
    second = wj.initial_state(scene, permuted, params)
    np.testing.assert_allclose(np.asarray(second.derivatives),
                               np.asarray(first.derivatives)[:, order], rtol=1e-9, atol=1e-9)
