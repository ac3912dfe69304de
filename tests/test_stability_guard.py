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


@pytest.mark.parametrize("law", ["schulz", "lennard_jones"])
def test_laws_acting_beyond_contact_get_a_usable_time_step(law):
    # the impact-duration bound once took the closing distance of an impact that stops short
    # of contact as zero: a warm Schulz or Lennard-Jones gas got dt ~ 1e-13
    particles, box = wj.configurations.random_box(40, 0.3, bidisperse=True, seed=5)
    particles = wj.configurations.thermal_velocities(particles, 0.1, seed=6)
    scene = wj.Scene(box, repulsion=law)
    safe = stability.max_stable_time_step(scene, particles, wj.Params())
    assert safe > 1e-3
    # stable and accurate there (Schulz's force step at xi0 keeps its energy error first order
    # in dt, Fig. 1.7's gamma ~ 0.8: 1.2e-3 measured here)
    assert drift(scene, particles, safe) < 5e-3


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


def test_guard_counts_the_body_force_speed():
    """A strong gravity gives falling disks impact speeds the guard must resolve (issue 39:
    dt = 4e-3 passed at g = 300 and blew up at step 119); at g = 1 the same dt is refused by
    the contact stiffness as before, and the fall speed is named when it decides."""
    parts, channel = wj.configurations.regular_pile(3)
    pos = np.array(parts.position)
    pos[parts.mobile, 1] *= 8.0  # the layers spread up the channel: they fall onto the floor
    parts = parts._replace(position=pos)
    scene = wj.Scene(channel, repulsion="hertz", bridges="minimal", body_forces="gravity")
    stiff = wj.Params(stiffness=1e5)  # A = 1e5: the column's weight at g = 300 is carried
    weak = stability.max_stable_time_step(scene, parts, stiff.replace(gravity=1.0))
    strong = stability.max_stable_time_step(scene, parts, stiff.replace(gravity=300.0))
    assert strong < weak / 1.5
    with pytest.raises(wj.UnstableTimeStepError, match="free fall under g = 300"):
        stability.check_time_step(scene, parts, stiff.replace(dt=strong * 1.5, gravity=300.0))


def test_a_law_that_cannot_carry_the_weight_is_refused():
    """The alpha = 0.5 spring with A = 1e3 pushes 250 at full overlap: a three-layer pile at
    g = 300 (a column weight of ~1.4e3) would sink through itself at any time step."""
    parts, channel = wj.configurations.regular_pile(3)
    scene = wj.Scene(channel, bridges="minimal", body_forces="gravity")
    with pytest.raises(wj.InvalidInputError, match="cannot carry the weight"):
        stability.check_time_step(scene, parts, wj.Params(dt=1e-5, gravity=300.0))
    stability.check_time_step(scene, parts, wj.Params(dt=1e-5, gravity=300.0, stiffness=1e5))
