"""A batch split over two host devices gives the same numbers as one device."""

import os
import subprocess
import sys

SCRIPT = r"""
import numpy as np, jax
import wetjax as wj
assert len(jax.devices()) == 2, jax.devices()
particles, box = wj.scenes.random_box(40, 0.5, seed=3)
scene = wj.Scene(box, bridges="minimal", drag=True, record=("kinetic_energy", "bridges"))
particles = wj.scenes.thermal_velocities(particles, 0.5, seed=1)
params = wj.Params(dt=5e-4, drag=np.array([0.0, 0.1, 0.2, 0.3]), rupture_separation=0.05)
one = wj.initial_states(scene, particles, params)
split = wj.sharding.shard_batch(one)
assert len(split.derivatives.sharding.device_set) == 2
a = wj.run(scene, one, params, 2000, record_every=500)
b = wj.run(scene, split, params, 2000, record_every=500)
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
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "OK" in out.stdout
