"""The compile budget (wetjax/sim/compile_budget.py): XLA maps memory regions per compiled
program, Linux caps them per process, and wetjax drops its compilation caches before a run
when the process nears the cap instead of segfaulting inside XLA."""

import jax
import jax.numpy as jnp

import wetjax as wj
from wetjax.sim import chunks, compile_budget


def _shifted_sine(x):
    return jnp.sin(x) + 1.0


def test_live_programs_hold_mappings_and_a_release_returns_them():
    fn = jax.jit(_shifted_sine)
    compile_budget.release()
    before = compile_budget.map_count()
    for n in range(1, 61):  # 60 programs, one per shape, alive in fn's cache
        fn(jnp.ones(n)).block_until_ready()
    grown = compile_budget.map_count()
    assert grown - before > 120  # measured: ~12 mappings per program
    compile_budget.release()
    assert compile_budget.map_count() < grown - (grown - before) // 2


def test_run_drops_the_caches_only_near_the_limit(monkeypatch):
    particles, box = wj.configurations.random_box(12, 0.3, seed=2)
    scene = wj.Scene(box, repulsion="hertz")
    params = wj.Params(dt=1e-3)
    state = wj.initial_state(scene, particles, params)
    wj.run(scene, state, params, 20)
    assert chunks._compiled_chunk.cache_info().currsize > 0
    released = compile_budget.releases
    wj.run(scene, state, params, 20)  # far from the limit: nothing dropped
    assert compile_budget.releases == released
    assert chunks._compiled_chunk.cache_info().currsize > 0
    # a process that has used most of its mappings: the next run drops the caches first
    monkeypatch.setattr(compile_budget, "max_map_count", lambda: compile_budget.map_count())
    first = wj.run(scene, state, params, 20).state
    assert compile_budget.releases == released + 1
    monkeypatch.undo()
    # and runs on, recompiling what it needs, to the same state
    again = wj.run(scene, state, params, 20).state
    assert bool(jnp.all(first.position == again.position))
