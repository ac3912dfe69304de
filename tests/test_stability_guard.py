"""The time-step guard on both sides: it accepts dt that run accurately and refuses dt that
are really unstable or inaccurate (calibrated by experiments/accuracy.py)."""

import numpy as np
import pytest

import wetjax as wj
from wetjax import stability


@pytest.fixture(scope="module")
def hertz_gas():
    particles, box = wj.configurations.random_box(40, 0.4, seed=21)
    particles = wj.configurations.thermal_velocities(particles, 0.1, seed=22)
    return particles, wj.Scene(box, repulsion="hertz")


def drift(scene, particles, dt, t_end=1.0):
    params = wj.Params(dt=dt)
    s = wj.initial_state(scene, particles, params, check_dt=False)
    steps = int(round(t_end / dt))
    try:
        every = max(steps // 20, 1) if steps % 20 == 0 else steps
        e = wj.run(scene, s, params, steps, wj.Record(("total_energy",), every))["total_energy"]
    except wj.UnstableRunError:
        return np.inf
    e0 = float(wj.observables.total_energy(scene, s, params))
    return float(np.max(np.abs(e - e0)) / abs(e0))


def test_guard_accepts_an_accurate_time_step(hertz_gas):
    particles, scene = hertz_gas
    safe = stability.max_stable_time_step(scene, particles, wj.Params())
    stability.check_time_step(scene, particles, wj.Params(dt=safe))  # accepted
    assert drift(scene, particles, safe) < 1e-3


def test_guard_refuses_a_time_step_that_fails(hertz_gas):
    particles, scene = hertz_gas
    safe = stability.max_stable_time_step(scene, particles, wj.Params())
    bad = 32 * safe
    with pytest.raises(wj.UnstableTimeStepError):
        stability.check_time_step(scene, particles, wj.Params(dt=bad))
    assert drift(scene, particles, bad) > 1e-2


def test_guard_follows_stiffness_and_impact_speed():
    p = wj.make_particles([[3.0, 4.0], [4.2, 4.0]], 0.5, velocity=[[0.5, 0.0], [-0.5, 0.0]])
    fast = p._replace(velocity=20 * np.asarray(p.velocity))
    scene = wj.Scene(wj.PeriodicBox(8.0), repulsion="hertz")
    slow_dt = stability.max_stable_time_step(scene, p, wj.Params())
    fast_dt = stability.max_stable_time_step(scene, fast, wj.Params())
    stiff_dt = stability.max_stable_time_step(scene, p, wj.Params(stiffness=1e5))
    assert fast_dt < slow_dt and stiff_dt < slow_dt


def test_dense_packing_protocol_reaches_target():
    particles, box = wj.protocols.dense_packing(40, 0.8, seed=2, stages=8)
    phi = float(np.sum(np.pi * particles.radius**2)) / box.area
    assert phi == pytest.approx(0.8, rel=1e-9)
    pos = particles.position
    d = np.asarray(box.displacement(pos[:, None], pos[None]))
    r = np.sqrt((d**2).sum(-1))
    np.fill_diagonal(r, np.inf)
    overlap = (particles.radius[:, None] + particles.radius[None]) - r
    assert overlap.max() < 0.1  # relaxed: no deep overlaps left
