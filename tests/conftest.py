import os

import numpy as np
import pytest

import wetjax as wj

# Tests are small and short: most of their time is XLA compiling, not running. Two settings
# compile the engine's programs faster and run them slower, a net win at test sizes: LLVM at
# -O0 (~1.6x faster compiles, ~3x slower runs) and XLA's older CPU fusion emitters instead of
# the MLIR ones (a 40-disk wet chunk: 2.5 s -> 0.7-1.1 s to compile at -O0; 1000 steps of 400
# disks run 0.42 s instead of 0.36 s; tests/test_engine.py + test_bridges.py on one core: see
# docs/performance.md). Set in pytest_configure, before collection and before JAX creates its
# backend (importing wetjax does not create it), so the xdist workers and every subprocess a
# test starts inherit them, while a script that imports this module is unchanged;
# WETJAX_TEST_XLA_OPT=default compiles as users do. The build changes round-off (-O0 contracts
# no multiply-add), so the tests of bit-identity with stored states run under users' settings:
# :func:`users_build`.
TEST_BUILD_FLAGS = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")


def _cache_folder() -> str:
    import tempfile

    import jax

    # one folder per JAX version, so that no entry of another version is ever read
    return os.path.join(tempfile.gettempdir(), f"wetjax-test-jax-cache-{jax.__version__}")


TEST_JAX_CACHE = _cache_folder()


def _use_test_build() -> None:
    if os.environ.get("WETJAX_TEST_XLA_OPT", "0") != "default":
        flags = os.environ.get("XLA_FLAGS", "").split()
        for flag in TEST_BUILD_FLAGS:
            if _name(flag) not in {_name(f) for f in flags}:  # the caller's setting stays
                flags.append(flag)
        os.environ["XLA_FLAGS"] = " ".join(flags)


def _name(flag: str) -> str:
    return flag.split("=")[0]


# the tests run float64 scenes (the default); float32 ones run in single precision regardless
wj.enable_float64()


@pytest.fixture(scope="session")
def experiment_import():
    """``experiment_import("isochoric.rows")``: a module of experiments/ (not a package on
    the path), imported with the folder on sys.path for the import only."""
    import importlib
    import sys

    folder = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                          "experiments")

    def load(name: str):
        sys.path.insert(0, folder)
        try:
            return importlib.import_module(name)
        finally:
            sys.path.remove(folder)
    return load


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
    _use_test_build()
    config.addinivalue_line("markers", "long: one of the suite's longest tests (most take "
                            "> 10 s), started first (pytest_collection_modifyitems)")
    # under pytest-xdist (the README's `-n 2`) each worker runs on its own core: XLA's CPU
    # runtime is faster on one core than spread over two (wetjax.cores), and the two workers
    # then do not compete for both
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if worker.startswith("gw"):
        cores = wj.cores.available_cores()
        wj.cores.use_cores({cores[int(worker[2:]) % len(cores)]})
    # A persistent compilation cache (one folder per JAX version, shared by the xdist workers
    # and, through the environment, by every subprocess a test starts: CLI runs, notebook
    # kernel, cluster workers): identical programs built from fresh closures (a new neighbour
    # cutoff, a new scene, a module's programs dropped after it) are read back instead of
    # recompiled. One worker on one core: 2257 s without it, 1836 s with it starting empty
    # (2026-12-24). WETJAX_TEST_JAX_CACHE=0 turns it off. It crashed 3 of 4 suites on
    # 2026-12-20, inside its get/put at runner.run's compile, before each module's programs
    # were dropped (_drop_compiled_programs): most likely the exhaustion of memory mappings
    # found behind the compile crash (compile_budget.py); no crash in it since.
    if os.environ.get("WETJAX_TEST_JAX_CACHE", "1") != "0":
        import jax

        os.environ["JAX_COMPILATION_CACHE_DIR"] = TEST_JAX_CACHE
        os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
        jax.config.update("jax_compilation_cache_dir", TEST_JAX_CACHE)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def pytest_collection_modifyitems(config, items):
    """The tests marked ``long`` first, in their order, then the rest. Under ``--dist
    worksteal`` a worker that runs dry steals from the end of the other's queue, so the long
    tests run while short ones remain to balance the end, instead of one long test (the
    notebook: ~85 s) ending the suite on one core while the other idles."""
    items.sort(key=lambda item: item.get_closest_marker("long") is None)


@pytest.fixture(autouse=True, scope="module")
def _drop_compiled_programs():
    """Each module's compiled programs are dropped after it. XLA maps ~12 memory regions per
    live program and Linux allows 65,530 per process: a worker that kept every program of half
    the suite ran out and segfaulted while compiling (wetjax/sim/compile_budget.py)."""
    yield
    from wetjax.sim import compile_budget

    compile_budget.release()


def users_build(test):
    """Run ``test`` compiled as users' programs are (LLVM -O3): in this process where the suite
    already does (``WETJAX_TEST_XLA_OPT=default``), else as a pytest subprocess of that one test
    with that setting. For tests of bit-identity with states stored by a default build."""
    return _rebuilt(test, ())


def run_bound(test):
    """Run ``test`` at LLVM -O3 (as :func:`users_build` does) because it spends its time
    running, not compiling: the -O0 build runs ~3x slower, which costs more than the ~5 s of a
    subprocess start (the disordered-pile calibration: 65 s in the suite's build, 33 s at -O3,
    one core, no cache). Measured per test; most tests compile more than they run."""
    return _rebuilt(test, ())


def fusion_emitters(test):
    """Run ``test`` with XLA's default (MLIR) CPU fusion emitters, at -O0, as a subprocess: for
    tests that compare two differently built programs bit for bit (the fast loops against the
    plain step, two-level slots against dense ones, one device against two). Users' programs
    keep those equalities; the older emitters of the suite's build round some fusions
    differently (1e-15 to 1e-10 relative), so there they hold only to round-off."""
    return _rebuilt(test, (TEST_BUILD_FLAGS[0],))


def _rebuilt(test, flags):
    """``test`` run in a pytest subprocess whose XLA flags are the caller's but the suite's
    build flags, plus ``flags`` (in this process if the suite already runs users' build)."""
    import functools
    import subprocess
    import sys

    @functools.wraps(test)
    def run(*args, **kwargs):
        if os.environ.get("WETJAX_TEST_XLA_OPT", "0") == "default":  # users' build already
            return test(*args, **kwargs)
        env = dict(os.environ, WETJAX_TEST_XLA_OPT="default")
        kept = [f for f in env.get("XLA_FLAGS", "").split() if f not in TEST_BUILD_FLAGS]
        env["XLA_FLAGS"] = " ".join(kept + [f for f in flags
                                            if _name(f) not in {_name(k) for k in kept}])
        env.pop("PYTEST_XDIST_WORKER", None)
        # this test's node id, with its parameters: "tests/test_x.py::test_y[a] (call)"
        node = os.environ.get("PYTEST_CURRENT_TEST", "").rsplit(" ", 1)[0] or (
            f"{sys.modules[test.__module__].__file__}::{test.__name__}")
        # from the repository root, to which pytest's node ids are relative
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                              node], env=env, capture_output=True, text=True, timeout=1200,
                             cwd=root)
        assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
        assert "1 passed" in out.stdout, out.stdout[-2000:]

    return pytest.mark.long(run)  # a process start and a full compile: among the longest
