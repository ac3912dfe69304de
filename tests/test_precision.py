"""The mixed precision mode (``Scene(dtype="mixed")``): a float64 state whose pair laws run in
float32 on float64 differences. Its forces agree with float64's to float32 round-off, its state
and books stay float64, and a short wet run follows the float64 trajectory."""

from __future__ import annotations

import os

import numpy as np
import pytest

import wetjax as wj
from wetjax.sim.evaluate import evaluate_state


def _wet_gas(dtype, damping=False):
    gas, box = wj.configurations.random_box(120, 0.45, seed=2)
    gas = wj.configurations.thermal_velocities(gas, 0.5, seed=3)
    scene = wj.Scene(box, repulsion="nonlinear_spring", bridges="minimal", damping=damping,
                     body_forces=("cosine_drive",), dtype=dtype)
    params = wj.Params(dt=5e-4, drive_amplitude=0.02, rupture_separation=0.05)
    return scene, wj.initial_state(scene, gas, params), params


@pytest.mark.parametrize("damping", [False, True])
def test_mixed_forces_agree_with_float64_to_single_round_off(damping):
    scene64, s64, params = _wet_gas("float64", damping)
    scene_m, s_m, _ = _wet_gas("mixed", damping)
    # a state with overlaps and stretched bridges: run the float64 scene a little first
    s64 = wj.run(scene64, s64, params, 400).state
    s_m = s_m.replace(derivatives=s64.derivatives, bridges=s64.bridges,
                      neighbors=s64.neighbors, slots=s64.slots)
    f64 = np.asarray(evaluate_state(scene64, s64, params).force)
    ev = evaluate_state(scene_m, s_m, params)
    fm = np.asarray(ev.force)
    assert fm.dtype == np.float64 and ev.potential_energy.dtype == np.float64
    scale = np.abs(f64).max()
    assert scale > 0.1  # the state has real contacts
    err = np.abs(fm - f64).max() / scale
    # float32 arithmetic (not float64) at its round-off: an overlap contact - r computed in
    # float32 carries an absolute error ~ 6e-8 (relative 1e-4 of a 1e-3 overlap), which the
    # spring turns into ~1e-6 of the largest force
    assert 1e-12 < err < 1e-5
    e64 = float(evaluate_state(scene64, s64, params).potential_energy)
    assert abs(float(ev.potential_energy) - e64) <= 1e-5 * abs(e64) + 1e-9


def test_mixed_run_keeps_a_float64_state_and_follows_the_float64_trajectory():
    scene64, s64, params = _wet_gas("float64")
    scene_m, s_m, _ = _wet_gas("mixed")
    record = wj.Record(("total_energy", "energy_injected", "energy_dissipated"), every=100)
    r64 = wj.run(scene64, s64, params, 600, record)
    rm = wj.run(scene_m, s_m, params, 600, record)
    assert rm.state.position.dtype == np.float64 and rm.state.books.injected.dtype == np.float64
    assert np.abs(np.asarray(rm.state.position) - np.asarray(r64.state.position)).max() < 1e-4
    # the energy books close as well as float64's do at this dt
    def residual(rec):
        e, w_in, w_out = (np.asarray(rec[k]) for k in
                          ("total_energy", "energy_injected", "energy_dissipated"))
        return np.abs((e - e[0]) - ((w_in - w_in[0]) - (w_out - w_out[0]))).max()
    assert residual(rm.records) < 2 * residual(r64.records) + 1e-6


def test_mixed_is_a_scene_file_dtype_and_bad_dtypes_name_it():
    with pytest.raises(wj.InvalidInputError, match="'mixed'"):
        wj.Scene(wj.PeriodicBox(10.0), dtype="float16")
    import tomllib
    path = os.path.join(os.path.dirname(wj.__file__), "jobs", "examples", "wet_pile.toml")
    data = tomllib.load(open(path, "rb"))
    data.setdefault("scene", {})["dtype"] = "mixed"
    spec = wj.scenefile.from_dict(data)
    particles, boundary = spec.build()
    assert spec.dtype == "mixed" and spec.scene(boundary).dtype == "mixed"
