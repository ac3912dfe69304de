import os
import signal
import subprocess
import sys
import textwrap

import jax
import numpy as np

import wetjax as wj
from wetjax import checkpoint


def wet_gas():
    particles, box = wj.configurations.random_box(30, 0.45, seed=11)
    particles = wj.configurations.thermal_velocities(particles, 0.3, seed=12)
    scene = wj.Scene(box, repulsion="hertz", bridges="minimal")
    return particles, scene, wj.Params(dt=1e-3)


def assert_states_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))


def test_resume_is_bit_identical(tmp_path):
    particles, scene, params = wet_gas()
    s0 = wj.initial_state(scene, particles, params)
    full = wj.run(scene, s0, params, 800, chunk_steps=200).state
    half = wj.run(scene, s0, params, 400, chunk_steps=200).state
    path = tmp_path / "ckpt.npz"
    checkpoint.save(str(path), half, {"steps_done": 400})
    restored = checkpoint.load(str(path), scene)
    assert_states_equal(restored, half)
    assert checkpoint.metadata(str(path)) == {"steps_done": 400}
    resumed = wj.run(scene, restored, params, 400, chunk_steps=200).state
    assert_states_equal(resumed, full)


def test_killed_run_resumes_from_last_checkpoint(tmp_path):
    path = tmp_path / "run.npz"
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        import wetjax as wj
        wj.enable_float64()
        from wetjax import checkpoint
        from test_checkpoint import wet_gas
        particles, scene, params = wet_gas()
        s0 = wj.initial_state(scene, particles, params)
        def hook(state, records):
            checkpoint.save({str(path)!r}, state, {{"step": int(state.step)}})
            print("saved", int(state.step), flush=True)
        wj.run(scene, s0, params, 10_000_000, chunk_steps=100, on_chunk=hook)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    saved = 0
    for line in proc.stdout:
        saved = int(line.split()[1])
        if saved >= 300:
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    restored = checkpoint.load(str(path), wj_scene())
    step = int(restored.step)
    assert step >= 300 and step % 100 == 0
    particles, scene, params = wet_gas()
    s0 = wj.initial_state(scene, particles, params)
    reference = wj.run(scene, s0, params, step, chunk_steps=100).state
    assert_states_equal(restored, reference)
    # and it continues
    wj.run(scene, restored, params, 100)
    # a kill that lands inside a save leaves that save's temporary (at most one), never a
    # torn checkpoint; remove_temporaries clears it
    assert len(checkpoint.remove_temporaries(str(tmp_path))) <= 1
    assert not any(name.startswith(".ckpt-") for name in os.listdir(tmp_path))


def wj_scene():
    return wet_gas()[1]


def test_batched_checkpoint_round_trip(tmp_path):
    particles, scene, _ = wet_gas()
    params = wj.Params(dt=1e-3, rupture_separation=np.array([0.01, 0.05]))
    states = wj.initial_states(scene, particles, params)
    states = wj.run(scene, states, params, 200).state
    checkpoint.save(str(tmp_path / "b.npz"), states)
    assert_states_equal(checkpoint.load(str(tmp_path / "b.npz"), scene), states)
