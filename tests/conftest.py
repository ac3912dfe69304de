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

    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if worker.startswith("gw"):
        cores = wj.cores.available_cores()
        wj.cores.use_cores({cores[int(worker[2:]) % len(cores)]})
    # WETJAX_TEST_JAX_CACHE=1: identical programs built from fresh closures (a new neighbour
    # cutoff, a new scene) hit a persistent compilation cache (one folder per test process,
    # removed at its end) instead of recompiling. Off by default: with it, a run of the whole
    # suite in one process crashed twice at the same test in JAX's serialisation of an executable
    # (a segfault in compilation_cache.put/get_executable_and_time, not reproducible with that
    # test's file alone)
    if os.environ.get("WETJAX_TEST_JAX_CACHE") == "1":
        import tempfile

        import jax

        config._wetjax_jax_cache = tempfile.mkdtemp(prefix="wetjax-test-jax-cache-")
        jax.config.update("jax_compilation_cache_dir", config._wetjax_jax_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def pytest_unconfigure(config):
    import shutil

    folder = getattr(config, "_wetjax_jax_cache", None)
    if folder:
        shutil.rmtree(folder, ignore_errors=True)
