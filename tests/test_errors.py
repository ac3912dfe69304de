import math

import numpy as np
import pytest

import wetjax as wj


@pytest.fixture
def pair():
    p = wj.make_particles([[2.0, 2.0], [3.2, 2.0]], 0.5)
    return p, wj.Scene(wj.PeriodicBox(6.0), bridges="minimal")


def test_negative_or_zero_radius(pair):
    p, scene = pair
    for bad in (-0.5, 0.0, float("nan")):
        q = p._replace(radius=np.array([0.5, bad]))
        with pytest.raises(wj.InvalidInputError, match="radii must be finite and > 0"):
            wj.initial_state(scene, q, wj.Params())


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("rupture_separation", -0.01, "rupture_separation must be >= 0"),
        ("capillary_force", -1.0, "capillary_force must be >= 0"),
        ("stiffness", -1.0, "stiffness must be >= 0"),
        ("dt", 0.0, "dt must be > 0"),
        ("gravity", float("nan"), "gravity is not finite"),
        ("tilt", float("inf"), "tilt is not finite"),
    ],
)
def test_bad_parameters(pair, field, value, match):
    p, scene = pair
    with pytest.raises(wj.InvalidInputError, match=match):
        wj.initial_state(scene, p, wj.Params().replace(**{field: value}))


def test_unknown_parameter_name():
    with pytest.raises(wj.InvalidInputError, match="unknown parameter"):
        wj.Params().replace(sc2=0.1)


def test_nan_positions_and_bad_shapes(pair):
    p, scene = pair
    with pytest.raises(wj.InvalidInputError, match="NaN"):
        wj.initial_state(scene, p._replace(position=np.array([[1.0, np.nan], [2, 2]])), wj.Params())
    with pytest.raises(wj.InvalidInputError, match="shape"):
        wj.make_particles(np.zeros((3, 3)), 0.5)


def test_overlapping_immobile_disks():
    p = wj.make_particles([[1.0, 0.5], [1.9, 0.5], [1.5, 1.5]], 0.5, mobile=[False, False, True])
    with pytest.raises(wj.InvalidInputError, match="immobilized disks 0 and 1 overlap"):
        wj.initial_state(wj.Scene(wj.Channel(6.0)), p, wj.Params())


def test_time_step_beyond_stable_limit(pair):
    p, scene = pair
    with pytest.raises(wj.UnstableTimeStepError, match="Use dt <=") as err:
        wj.initial_state(scene, p, wj.Params(dt=0.01))
    # the safe dt it proposes is accepted
    wj.initial_state(scene, p, wj.Params(dt=err.value.safe_dt))


def test_box_too_small_for_cutoff():
    p = wj.make_particles([[0.5, 0.5], [1.7, 0.5]], 0.5)
    with pytest.raises(wj.InvalidInputError, match="too small for the neighbour cutoff"):
        wj.initial_state(wj.Scene(wj.PeriodicBox(2.5), bridges="minimal"), p, wj.Params())


def test_unpackable_area_fraction():
    with pytest.raises(wj.InvalidInputError, match="cannot be packed"):
        wj.configurations.random_box(50, 0.95)
    with pytest.raises(wj.InvalidInputError, match="beyond random sequential addition"):
        wj.configurations.random_box(50, 0.7)


def test_scene_errors():
    with pytest.raises(wj.InvalidInputError, match="unknown integrator"):
        wj.Scene(wj.PeriodicBox(6.0), integrator="rk4")
    with pytest.raises(wj.InvalidInputError, match="unknown observable"):
        wj.Record(("entropy",))
    with pytest.raises(wj.InvalidInputError, match="need a wet scene"):
        wj.Record(("bridges",)).check(wj.Scene(wj.PeriodicBox(6.0)))
    with pytest.raises(wj.InvalidInputError, match="Record.every"):
        wj.Record(("kinetic_energy",), every=0)
    with pytest.raises(wj.InvalidInputError, match="PeriodicBox.width"):
        wj.PeriodicBox(-1.0)


def test_parameters_beyond_state_cutoff(pair):
    p, scene = pair
    params = wj.Params()
    s = wj.initial_state(scene, p, params)
    with pytest.raises(wj.InvalidInputError, match="max_rupture_separation"):
        wj.run(scene, s, params.replace(rupture_separation=0.5), 10)
    wide = wj.initial_state(scene, p, params, max_rupture_separation=0.5)
    wj.run(scene, wide, params.replace(rupture_separation=0.5), 10)


def test_smooth_bridge_needs_width(pair):
    p, _ = pair
    scene = wj.Scene(wj.PeriodicBox(6.0), bridges="minimal_smooth")
    with pytest.raises(wj.InvalidInputError, match="rupture_width"):
        wj.initial_state(scene, p, wj.Params())


def test_guard_accepts_thesis_settings():
    """The guard must not refuse the thesis's own runs (dt = 1e-4, A = 1e3, alpha = 0.5)."""
    parts, channel = wj.configurations.regular_pile(3)
    scene = wj.Scene(channel, bridges="minimal", body_forces="gravity")
    wj.stability.check_time_step(
        scene, parts, wj.Params(dt=1e-4, gravity=1.0, tilt=math.radians(80))
    )


def test_import_changes_no_jax_setting_and_float64_needs_it_switched_on():
    """``import wetjax`` leaves jax_enable_x64 alone; a float64 scene under 32-bit JAX is refused
    with the advice, a float32 scene runs (a fresh process: this one has x64 on)."""
    import subprocess
    import sys

    script = (
        "import jax, wetjax as wj\n"
        "assert not jax.config.read('jax_enable_x64')\n"
        "p, box = wj.configurations.random_box(10, 0.3, seed=0)\n"
        "try:\n"
        "    wj.initial_state(wj.Scene(box), p, wj.Params())\n"
        "except wj.InvalidInputError as e:\n"
        "    assert 'enable_float64' in str(e), e\n"
        "else:\n"
        "    raise SystemExit('float64 scene accepted under 32-bit JAX')\n"
        "s = wj.initial_state(wj.Scene(box, dtype='float32'), p, wj.Params())\n"
        "assert str(s.position.dtype) == 'float32'\n"
        "print('ok')\n")
    env = {k: v for k, v in __import__("os").environ.items() if k != "JAX_ENABLE_X64"}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env=env, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def test_energy_growth_stops_a_run_that_no_step_check_catches():
    """Issue 20, point 10: two disks colliding in a box at a time step far beyond the guard
    gain energy in a collision without any step jumping; the per-chunk energy balance stops the
    run, with the state at the start of the chunk."""
    import numpy as np

    from wetjax.errors import EnergyGrowthError

    p = wj.Particles(np.array([[2.0, 2.0], [2.98, 2.0]]), np.full(2, 0.5), np.zeros(2, int),
                     np.ones(2, bool))
    scene = wj.Scene(wj.PeriodicBox(8.0))
    params = wj.Params(dt=8e-3)
    state = wj.initial_state(scene, p, params, check_dt=False)
    quiet = wj.run(scene, state, params, 4000, chunk_steps=200, check_energy=False)
    assert np.all(np.isfinite(np.asarray(quiet.state.derivatives)))  # the step checks pass
    with pytest.raises(EnergyGrowthError, match="created energy between steps") as info:
        wj.run(scene, state, params, 4000, chunk_steps=200)
    err = info.value
    assert err.end_step == err.step + 200 and err.created > 0
    assert int(err.last_good_state.step) == err.step
    # at the guard's time step the same collisions pass the check
    safe = params.replace(dt=wj.stability.max_stable_time_step(scene, p, params))
    wj.run(scene, wj.initial_state(scene, p, safe), safe, 4000, chunk_steps=200)
