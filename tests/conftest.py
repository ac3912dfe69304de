import numpy as np
import pytest

import wetjax as wj

# the tests run float64 scenes (the default); float32 ones run in single precision regardless
wj.enable_float64()


@pytest.fixture
def gas():
    """40 bidisperse disks at area fraction 0.4 with thermal velocities (small, fast)."""
    particles, box = wj.configurations.random_box(40, 0.4, seed=3)
    return wj.configurations.thermal_velocities(particles, 0.05, seed=4), box


def pair_set(state):
    """The bridged pairs of a state as a set of (i, j), i < j."""
    idx = np.asarray(state.neighbors.idx)
    mask = np.asarray(state.bridges)
    i, k = np.nonzero(mask)
    j = idx[i, k]
    return {(int(a), int(b)) for a, b in zip(i, j, strict=True) if a < b}


def pytest_configure(config):
    # under pytest-xdist (the README's `-n 2`) each worker runs on its own core: XLA's CPU
    # runtime is faster on one core than spread over two (wetjax.cores), and the two workers
    # then do not compete for both
    import os
    import tempfile

    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if worker.startswith("gw"):
        cores = wj.cores.available_cores()
        wj.cores.use_cores({cores[int(worker[2:]) % len(cores)]})
    # Under xdist (the README's command) identical programs built from fresh closures (a new
    # neighbour cutoff, a new scene) hit a persistent compilation cache shared by the workers
    # instead of recompiling (it only saves time; a run without it had done 29 % of the suite
    # after 7 minutes). Not in
    # a single process: there the whole suite crashed twice at the same test in JAX's
    # serialisation of an executable (a segfault in compilation_cache.put/get_executable_and_time;
    # that test's file alone passes). WETJAX_TEST_JAX_CACHE=0 or 1 overrides.
    choice = os.environ.get("WETJAX_TEST_JAX_CACHE", "1" if worker.startswith("gw") else "0")
    if choice == "1":
        import jax

        # one folder per JAX version, so that no entry of another version is ever read
        folder = os.path.join(tempfile.gettempdir(), f"wetjax-test-jax-cache-{jax.__version__}")
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
