import numpy as np
import pytest

import wetjax as wj


@pytest.fixture
def gas():
    """40 bidisperse disks at area fraction 0.4 with thermal velocities (small, fast)."""
    particles, box = wj.scenes.random_box(40, 0.4, seed=3)
    return wj.scenes.thermal_velocities(particles, 0.05, seed=4), box


def pair_set(state):
    """The bridged pairs of a state as a set of (i, j), i < j."""
    idx = np.asarray(state.neighbors.idx)
    mask = np.asarray(state.bridges)
    i, k = np.nonzero(mask)
    j = idx[i, k]
    return {(int(a), int(b)) for a, b in zip(i, j, strict=True) if a < b}
