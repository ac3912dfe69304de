"""A batch split over two host devices gives the same numbers as one device."""

import os
import subprocess
import sys

from conftest import TEST_BUILD_FLAGS

SCRIPT = r"""
import numpy as np, jax
import wetjax as wj
wj.enable_float64()
assert len(jax.devices()) == 2, jax.devices()
particles, box = wj.configurations.random_box(40, 0.5, seed=3)
scene = wj.Scene(box, bridges="minimal", drag=True)
record = wj.Record(("kinetic_energy", "bridges"), every=500)
particles = wj.configurations.thermal_velocities(particles, 0.5, seed=1)
params = wj.Params(dt=5e-4, drag=np.array([0.0, 0.1, 0.2, 0.3]), rupture_separation=0.05)
one = wj.initial_states(scene, particles, params)
split = wj.sharding.shard_batch(one)
assert len(split.derivatives.sharding.device_set) == 2
a = wj.run(scene, one, params, 2000, record)
b = wj.run(scene, split, params, 2000, record)
assert len(b.state.derivatives.sharding.device_set) == 2
for x, y in zip(jax.tree_util.tree_leaves(a.state), jax.tree_util.tree_leaves(b.state)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
np.testing.assert_array_equal(a["kinetic_energy"], b["kinetic_energy"])
try:
    wj.sharding.shard_batch(wj.initial_states(scene, particles, params.replace(drag=np.zeros(3))))
except wj.InvalidInputError as err:
    assert "evenly" in str(err)
else:
    raise AssertionError("3 replicas on 2 devices must be refused")
print("OK")
"""


def test_two_host_devices_match_one():
    # conftest's compile settings without its older fusion emitters (the sharded program rounds
    # as the one-device one only with the default ones: conftest.fusion_emitters), two devices
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split()
                     if f != TEST_BUILD_FLAGS[1])
    env = dict(os.environ, XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count=2")
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "OK" in out.stdout


def test_replicas_over_processes_match_single_runs():
    """run_replicas: every replica, run in a worker process confined to one core, equals the
    same replica run alone in this process, bit for bit (so the split cannot matter)."""
    import jax
    import numpy as np

    import wetjax as wj

    particles, box = wj.configurations.random_box(30, 0.5, seed=3)
    particles = wj.configurations.thermal_velocities(particles, 0.5, seed=1)
    scene = wj.Scene(box, bridges="minimal", drag=True)
    record = wj.Record(("kinetic_energy",), every=200)
    params = wj.Params(dt=5e-4, drag=np.array([0.0, 0.2, 0.4]), rupture_separation=0.05)
    results = wj.run_replicas(scene, particles, params, 600, record=record, processes=2)
    assert len(results) == 3
    for i, res in enumerate(results):
        p = params.replace(drag=float(params.drag[i]))
        alone = wj.run(scene, wj.initial_state(scene, particles, p), p, 600, record)
        for x, y in zip(jax.tree_util.tree_leaves(res.state),
                        jax.tree_util.tree_leaves(alone.state), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        np.testing.assert_array_equal(res["kinetic_energy"], alone["kinetic_energy"])
    # more drag, less kinetic energy: the replicas really got their own parameters
    assert results[0]["kinetic_energy"][-1] > results[2]["kinetic_energy"][-1]


def test_replicas_bad_input_is_refused_before_any_process_starts():
    import numpy as np
    import pytest

    import wetjax as wj

    particles, box = wj.configurations.random_box(30, 0.5, seed=3)
    scene = wj.Scene(box)
    with pytest.raises(wj.InvalidInputError, match="replicas"):
        wj.run_replicas(scene, [particles] * 2, wj.Params(dt=5e-4, drag=np.zeros(3)), 10)
    with pytest.raises(wj.InvalidInputError, match="cores"):
        wj.run_replicas(scene, particles, wj.Params(dt=5e-4), 10, cores=[10_000])
    with pytest.raises(wj.InvalidInputError):
        wj.run_replicas(scene, particles, wj.Params(dt=10.0), 10)  # beyond stable dt
    with pytest.raises(wj.InvalidInputError, match="cores"):
        wj.cores.use_cores([])


def test_replicas_checkpoint_and_resume_bit_identically(tmp_path):
    """run_replicas with a checkpoint folder: an ensemble stopped half-way and called again
    continues each replica where it stopped and ends exactly where an uninterrupted run ends;
    a checkpoint made for other parameters is refused."""
    import jax
    import numpy as np
    import pytest

    import wetjax as wj

    particles, box = wj.configurations.random_box(30, 0.5, seed=4)
    particles = wj.configurations.thermal_velocities(particles, 0.5, seed=2)
    scene = wj.Scene(box, bridges="minimal", drag=True)
    params = wj.Params(dt=5e-4, drag=np.array([0.1, 0.3]), rupture_separation=0.05)
    kw = {"record": wj.Record(("kinetic_energy",), every=100), "chunk_steps": 200,
          "processes": 2}
    # the uninterrupted runs in this process (test_replicas_over_processes_match_single_runs
    # shows a worker's replica equals its run alone): one pool fewer to start and compile
    whole = []
    for i in range(2):
        p = params.replace(drag=float(params.drag[i]))
        whole.append(wj.run(scene, wj.initial_state(scene, particles, p), p, 600, kw["record"],
                            chunk_steps=kw["chunk_steps"]))
    folder = tmp_path / "ensemble"
    half = wj.run_replicas(scene, particles, params, 200, checkpoint_dir=folder, **kw)
    assert sorted(p.name for p in folder.iterdir()) == ["replica-0.npz", "replica-1.npz"]
    assert all(int(r.state.step) == 200 for r in half)
    resumed = wj.run_replicas(scene, particles, params, 600, checkpoint_dir=folder, **kw)
    for a, b in zip(resumed, whole, strict=True):
        for x, y in zip(jax.tree_util.tree_leaves(a.state), jax.tree_util.tree_leaves(b.state),
                        strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        np.testing.assert_array_equal(a["kinetic_energy"], b["kinetic_energy"])
        assert a["kinetic_energy"].shape == (6,)
    with pytest.raises(wj.InvalidInputError, match="other parameters"):
        wj.run_replicas(scene, particles, params.replace(drag=np.array([0.1, 0.4])), 600,
                              checkpoint_dir=folder, **kw)
