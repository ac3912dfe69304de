"""wetjax's neighbour-list allocation (two compiled programs) against jax-md's own ``allocate``
(op by op): the same list, leaf for leaf, and the same static data but the update function."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wetjax as wj
from wetjax.sim import neighbors


def _same_list(ours, reference):
    for a, b in zip(jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(reference),
                    strict=True):
        assert a.dtype == b.dtype and np.array_equal(np.asarray(a), np.asarray(b))
    assert ours.max_occupancy == reference.max_occupancy
    assert ours.cell_list_capacity == reference.cell_list_capacity
    assert ours.cell_size == reference.cell_size and ours.format == reference.format


def _cases():
    gas, box = wj.configurations.random_box(60, 0.5, seed=5)
    pile, channel = wj.configurations.regular_pile(3, per_layer=6)
    # a 9-wide box with cells of 1.25: jax-md estimates the cell capacity on 6 cells a side
    # (it floors 9 / (9 / 7) to 6), and fills 7
    scattered = np.random.default_rng(0).uniform(0.0, 9.0, (40, 2))
    return [("box", box, gas.position, 1.1), ("channel", channel, pile.position, 1.05),
            ("dilute", box, gas.position[::6] * 1.0, 0.3),
            ("coarser estimate", wj.PeriodicBox(9.0, 9.0), scattered, 1.05)]


@pytest.mark.parametrize(("dtype", "extra"), [(jnp.float64, 0), (jnp.float32, 3)])
def test_allocation_is_jax_mds(extra, dtype):
    for name, boundary, position, cutoff in _cases():
        position = jnp.asarray(position, dtype)
        cells = boundary.cell_positions(position)
        ours = neighbors.allocate(boundary, cutoff, 0.2, position, extra)
        # jax-md's allocation as it is, its own cell-list functions and cell size
        fns = neighbors.neighbor_fns(boundary, cutoff, 0.2)
        reference = fns.allocate(cells, extra_capacity=extra)
        assert (reference.idx.shape[1] == 0) == (name == "dilute" and extra == 0)
        if reference.idx.shape[1] == 0:  # no pair in reach: one slot, as allocate gives
            reference = fns.allocate(cells, extra_capacity=extra + 1)
        assert ours.cell_list_fn is not None and ours.cell_list_fn is not reference.cell_list_fn
        _same_list(ours, reference)
        # and it rebuilds like jax-md's list: the same list after the disks move
        moved = boundary.cell_positions(position + 0.05)
        _same_list(fns.update(moved, ours), fns.update(moved, reference))


def test_a_box_too_small_for_a_cell_list_takes_jax_mds_allocation():
    gas, box = wj.configurations.random_box(12, 0.5, seed=2)
    assert neighbors._compiled_allocation(box, 1.5, 0.2) is None  # 4.4 wide, cells of 1.7
    nbrs = neighbors.allocate(box, 1.5, 0.2, gas.position)
    assert nbrs.cell_list_fn is None and nbrs.idx.shape == (12, nbrs.max_occupancy)
