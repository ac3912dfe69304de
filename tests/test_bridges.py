import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import pair_set

import wetjax as wj
from wetjax.model import bridges as bridge_ops
from wetjax.sim import advance as engine
from wetjax.sim import evaluate

F_LB, S_C = 1.0, 0.01


def two_disk_run(dt=1e-5, speed=0.5, steps=40_000):
    """Two disks approach head-on, touch, bounce, are pulled by the bridge, and fly apart."""
    p = wj.make_particles([[4.0, 5.0], [5.05, 5.0]], 0.5, velocity=[[speed, 0.0], [-speed, 0.0]])
    scene = wj.Scene(
        wj.PeriodicBox(10.0),
        repulsion="hertz",
        bridges="minimal",
    )
    record = wj.Record(("position", "velocity", "bridges", "total_energy", "kinetic_energy"),
                       every=10)
    params = wj.Params(dt=dt, capillary_force=F_LB, rupture_separation=S_C)
    state = wj.initial_state(scene, p, params)
    res = wj.run(scene, state, params, steps, record)
    return scene, params, state, res


def test_two_disk_bridge_life_cycle():
    scene, params, state0, res = two_disk_run()
    x = res["position"][:, :, 0]
    v = res["velocity"][:, :, 0]
    s = (x[:, 1] - x[:, 0]) - 1.0
    bridged = res["bridges"]
    m = np.pi * 0.25
    # no force before contact: velocities unchanged while s > 0 and never touched
    first_contact = int(np.argmax(s <= 0))
    assert first_contact > 0
    np.testing.assert_allclose(v[: first_contact - 1, 0], 0.5, rtol=0, atol=1e-12)
    assert not bridged[: first_contact - 1].any()
    # bridge on contact
    assert bridged[first_contact] == 1
    # constant pull while stretched: acceleration = -f_LB/m on disk 0 (towards disk 1)
    stretched = (s > 1e-4) & (s < S_C - 1e-4) & (bridged == 1)
    stretched[:first_contact] = False
    assert stretched.sum() > 20
    acc = np.gradient(v[:, 0], res["time"])
    np.testing.assert_allclose(acc[stretched][2:-2], F_LB / m, rtol=1e-6)
    # rupture beyond S_c, and never re-formed afterwards (no new contact)
    ruptured_at = first_contact + int(np.argmax(bridged[first_contact:] == 0))
    assert s[ruptured_at] > S_C and s[ruptured_at - 1] <= S_C + 1e-3
    assert not bridged[ruptured_at:].any()
    assert np.all(s[ruptured_at:] > S_C)
    books = res.state.books
    assert int(books.bridges_formed) == 1 and int(books.bridges_ruptured) == 1
    # energy: exactly f_LB S_c booked; the kinetic energy lost matches within integration error
    assert float(books.rupture) == pytest.approx(F_LB * S_C, rel=1e-12)
    k0 = float(res["kinetic_energy"][0])
    lost = float(2 * 0.5 * m * 0.5**2) - float(res["kinetic_energy"][-1])
    assert k0 == pytest.approx(2 * 0.5 * m * 0.25, rel=1e-12) or k0 < 2 * 0.5 * m * 0.25
    assert lost == pytest.approx(F_LB * S_C, rel=2e-3)


def test_rupture_loss_converges_with_dt():
    errs = []
    for dt in (4e-5, 2e-5, 1e-5):
        *_, res = two_disk_run(dt=dt, steps=int(0.4 / dt))
        m = np.pi * 0.25
        lost = 2 * 0.5 * m * 0.25 - float(res["kinetic_energy"][-1])
        errs.append(abs(lost - F_LB * S_C))
    assert errs[-1] < errs[0]


def test_no_reformation_until_contact():
    """A stretched pair beyond S_c that comes back to 0 < s < S_c stays unbridged."""
    mask = jnp.asarray([[True]])
    s_path = [0.005, 0.011, 0.005, 0.0001, -0.0001]
    active = jnp.asarray([[True]])
    states = []
    for s in s_path:
        mask = bridge_ops.update_mask(mask, jnp.asarray([[s]]), active, S_C)
        states.append(bool(mask[0, 0]))
    assert states == [True, False, False, False, True]


def test_remap_keeps_bridges_through_reordering():
    old_idx = jnp.asarray([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
    old_mask = jnp.asarray(
        [[True, False, True], [True, False, False], [False, False, False], [True, False, False]]
    )
    new_idx = jnp.asarray([[3, 1, 4, 4], [2, 0, 3, 4], [3, 1, 0, 4], [2, 0, 1, 4]])
    new = bridge_ops.remap(old_idx, old_mask, new_idx)
    assert np.array_equal(
        np.asarray(new),
        [
            [True, True, False, False],
            [False, True, False, False],
            [False, False, False, False],
            [False, True, False, False],
        ],
    )


def test_bridges_to_immobile_count_each_floor_bridge_once_per_replica():
    """Disks 0 and 1 immobile (a floor), 2 and 3 mobile; bridges 0-2, 1-2, 2-3 and 0-1 (floor to
    floor), each stored at both ends, padding slots (idx = N) stay False: two floor bridges."""
    idx = jnp.asarray([[1, 2, 4], [0, 2, 4], [0, 1, 3], [2, 4, 4]])
    mask = jnp.asarray([[True, True, False], [True, True, False], [True, True, True],
                        [True, False, False]])
    mobile = jnp.asarray([False, False, True, True])
    assert int(bridge_ops.to_immobile(mask, idx, mobile)) == 2
    assert int(bridge_ops.count(mask)) == 4
    # a batch of two: the same, and with disk 1 mobile (then only 0-1 and 0-2 reach the floor)
    batched = bridge_ops.to_immobile(jnp.stack([mask, mask]), jnp.stack([idx, idx]),
                                     jnp.stack([mobile, mobile.at[1].set(True)]))
    assert np.array_equal(np.asarray(batched), [2, 2])
    mobile_23 = jnp.asarray([False, True, True, True])
    assert int(bridge_ops.to_immobile(mask.at[0, 0].set(False).at[1, 0].set(False), idx,
                                      mobile_23)) == 1


def test_bridge_set_matches_dense_reference_through_rebuilds():
    particles, box = wj.configurations.random_box(40, 0.5, seed=3)
    particles = wj.configurations.thermal_velocities(particles, 1.0, seed=4)
    scene = wj.Scene(box, repulsion="hertz", bridges="minimal")
    params = wj.Params(dt=5e-4, rupture_separation=0.02)
    # tiny skin: rebuilds every few steps
    fast = wj.initial_state(scene, particles, params, skin=0.01)
    # huge skin: every pair within reach of the whole run, no rebuild at all
    dense = wj.initial_state(scene, particles, params, skin=0.45 * box.width - 1.3)
    step = jax.jit(engine.make_step(scene))
    changes = 0
    previous = pair_set(fast)
    for _ in range(600):
        fast, dense = step(fast, params), step(dense, params)
        current = pair_set(fast)
        assert current == pair_set(dense)
        changes += current != previous
        previous = current
    assert int(fast.books.rebuilds) >= 100 and int(dense.books.rebuilds) == 0
    assert (
        int(fast.books.bridges_ruptured) > 5 and changes > 10
    )  # bridges formed and ruptured along the way
    assert int(fast.books.lost_bridges) == 0
    # both directions of every bridge agree
    idx, mask = np.asarray(fast.neighbors.idx), np.asarray(fast.bridges)
    for i, k in zip(*np.nonzero(mask), strict=True):
        j = idx[i, k]
        assert mask[j][list(idx[j]).index(i)]


@pytest.mark.parametrize("x64", [True, False])
def test_bridge_event_counts_match_the_masks(x64):
    """Formed, ruptured (per slot: the caller halves them) and per-column rupture counts of one
    evaluation equal a direct count of the two masks, with the packed int64 reduction (x64 on,
    wetjax's default) and with the int32 fallback (a user who turned x64 off)."""
    rng = np.random.default_rng(3)
    old = rng.random((9, 40)) < 0.3
    new = rng.random((9, 40)) < 0.3
    with jax.enable_x64(x64):
        formed, per_disk, ruptured = jax.jit(evaluate._bridge_events)(jnp.asarray(old),
                                                                    jnp.asarray(new))
    assert int(formed) == int(np.sum(new & ~old))
    assert int(ruptured) == int(np.sum(old & ~new))
    np.testing.assert_array_equal(np.asarray(per_disk), np.sum(old & ~new, axis=0))
