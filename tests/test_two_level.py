"""The fast path's two-level slots (``wetjax.sim.neighbors.TwoLevelSlots``): the same steps as the
dense slots, bit for bit, and an overflow of their overflow block is repaired like any other."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import fusion_emitters

import wetjax as wj
from wetjax.sim import advance, neighbors, runner


@pytest.fixture(scope="module")
def wet_gas():
    particles, box = wj.configurations.random_box(200, 0.45, seed=5)
    particles = wj.configurations.thermal_velocities(particles, 0.2, seed=6)
    return particles, box


def _levels_for(state):
    """A main width that sends a good share of the disks to the overflow block."""
    idx = np.asarray(state.neighbors.idx)
    count = (idx < state.n).sum(1)
    width = max((idx.shape[1] + 1) // 2, int(np.ceil(count.max() / 2)))
    assert np.sum(count > width) > 5, "the test needs disks in the overflow block"
    return width, state.n


def test_masks_split_and_join_back(wet_gas):
    particles, box = wet_gas
    scene = wj.Scene(box, repulsion="hertz", bridges="minimal")
    st = wj.initial_state(scene, particles, wj.Params(dt=1e-3))
    idx = st.neighbors.idx
    width, columns = _levels_for(st)
    rng = np.random.default_rng(0)
    mask = jnp.asarray((rng.random(idx.shape) < 0.5) & (np.asarray(idx) < st.n)).T
    tl, over = neighbors.two_level(st.radius, st.mobile, idx, st.slots, width, columns)
    assert not bool(over)
    back = neighbors.join_mask(neighbors.split_mask(mask, tl), tl)
    np.testing.assert_array_equal(np.asarray(back), np.asarray(mask))
    # too few overflow columns: flagged
    _, over = neighbors.two_level(st.radius, st.mobile, idx, st.slots, width, 2)
    assert bool(over)


@pytest.mark.parametrize("dtype", ["float64", "mixed"])
@fusion_emitters
def test_two_level_steps_equal_the_dense_steps(wet_gas, dtype):
    """Forces continue each disk's main sum over its overflow column in slot order: positions,
    bridge masks and books equal the dense slots' bit for bit, through rebuilds."""
    particles, box = wet_gas
    scene = wj.Scene(box, repulsion="hertz", bridges="minimal", damping=True, dtype=dtype)
    params = wj.Params(dt=1e-3, rupture_separation=0.05)
    st = wj.initial_state(scene, particles, params)
    levels = _levels_for(st)
    n = 800
    out = {}
    for lv in (None, levels):
        fn = advance.make_advance(scene, levels=lv)
        out[lv] = jax.jit(lambda s, fn=fn: fn(s, params, n))(st)
    dense, two = out[None], out[levels]
    assert int(two.books.rebuilds) == int(dense.books.rebuilds) > 1
    assert int(two.books.bridges_ruptured) == int(dense.books.bridges_ruptured) > 0
    np.testing.assert_array_equal(np.asarray(two.derivatives), np.asarray(dense.derivatives))
    np.testing.assert_array_equal(np.asarray(two.bridges), np.asarray(dense.bridges))
    np.testing.assert_array_equal(np.asarray(two.ruptures_per_disk),
                                  np.asarray(dense.ruptures_per_disk))
    assert not bool(neighbors.overflowed(two.neighbors))
    assert isinstance(two.slots, neighbors.Slots)  # the stacked state carries the dense slots


@fusion_emitters
def test_overflow_block_overflow_is_repaired(wet_gas, monkeypatch):
    """A run whose overflow block is too small is re-run with more overflow columns (the list
    keeps its capacity) and ends where the dense run ends."""
    particles, box = wet_gas
    scene = wj.Scene(box, repulsion="hertz", bridges="minimal")
    params = wj.Params(dt=1e-3)
    st = wj.initial_state(scene, particles, params)
    width, _ = _levels_for(st)
    calls = []

    def levels(scene, state, headroom, slots="auto"):
        calls.append(headroom)
        return (width, 1) if len(calls) == 1 else (width, state.n)

    dense = wj.run(scene, st, params, 600, chunk_steps=200, slots="dense").state
    monkeypatch.setattr(runner, "_levels", levels)
    two = wj.run(scene, st, params, 600, chunk_steps=200).state
    assert len(calls) == 2 and calls[1] == 2 * calls[0]
    assert two.neighbors.idx.shape == st.neighbors.idx.shape
    np.testing.assert_array_equal(np.asarray(two.derivatives), np.asarray(dense.derivatives))
    np.testing.assert_array_equal(np.asarray(two.bridges), np.asarray(dense.bridges))


def test_choose_levels():
    n, k = 3000, 10
    rng = np.random.default_rng(1)
    count = np.clip(rng.poisson(5.3, n), 1, 9)
    idx = np.full((n, k), n)
    for i, c in enumerate(count):
        idx[i, :c] = (i + 1 + np.arange(c)) % n
    w, m = neighbors.choose_levels(idx)
    cost = {v: v * (n + min(n, int(np.ceil(1.5 * (count > v).sum())) + 16))
            for v in range(5, k) if count.max() <= 2 * v}
    assert w == min(cost, key=cost.get) and m == min(n, int(np.ceil(1.5 * (count > w).sum())) + 16)
    assert w * (n + m) < 0.9 * k * n
    assert neighbors.choose_levels(idx[:500, :], min_disks=2000) is None


@fusion_emitters
def test_averages_with_two_levels_equal_the_dense_ones(wet_gas, monkeypatch):
    """The sampler sees the stacked state (dense slots, (N, K) mask) inside the two-level loop."""
    particles, box = wet_gas
    scene = wj.Scene(box, repulsion="hertz", bridges="minimal")
    params = wj.Params(dt=1e-3)
    st = wj.initial_state(scene, particles, params)
    levels = _levels_for(st)
    avg = wj.Average(("kinetic_energy", "bridges", "profile_velocity", "profile_stress"),
                     sample_every=5, window=100, blocks=2, bins=wj.Bins(axis=0))
    out = {}
    for lv in (None, levels):
        monkeypatch.setattr(runner, "_levels",
                            lambda scene, state, headroom, slots="auto", lv=lv: lv)
        out[lv] = wj.run(scene, st, params, 400, chunk_steps=200, average=avg)
    for q in ("kinetic_energy", "bridges", "profile_velocity", "profile_stress"):
        np.testing.assert_array_equal(np.asarray(out[levels].averages.mean[q]),
                                      np.asarray(out[None].averages.mean[q]))
    np.testing.assert_array_equal(np.asarray(out[levels].state.derivatives),
                                  np.asarray(out[None].state.derivatives))


def test_levels_fit_keeps_room_for_the_overflow_disks():
    """The runner keeps the levels it used while the disks over W fill at most 80 % of M and none
    has more than 2 W partners (a kept (W, M) compiles nothing new)."""
    n, k = 100, 8
    idx = np.full((n, k), n)
    idx[:, :5] = 0
    idx[:10, 5:7] = 0  # 10 disks with 7 partners
    assert neighbors.levels_fit(idx, 5, 13)  # 10 <= 0.8 x 13
    assert not neighbors.levels_fit(idx, 5, 12)  # 10 > 0.8 x 12
    idx[0, :] = 0  # one disk with 8 partners
    assert not neighbors.levels_fit(idx, 3, 100)  # 8 > 2 x 3
