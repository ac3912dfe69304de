"""Trajectories, records and gradients stay bit-identical to stored states: the benchmark system
(dry and wet, float64 and float32), the demo piles, the stored sedimented pile (wet Hertz with
drag, damping and profiles, batched tilts, Verlet between walls), a driven Soulie gas with x
profiles, and a gradient and a tangent through the dynamics.

``tests/data/reference_trajectories.npz`` holds them. They were written by the engine of
4ea5030, before the layered restructure (which reproduced all of them bit for bit), and
rewritten once, deliberately, when Gear's start became cold at contacts within a step of onset:
that changed only the benchmark system, the float64 dry run by 1.7e-16 and the float32 wet run's
velocities by 2.4e-7 (one disk's fourth derivative dropped). ``python
tests/test_reference_trajectories.py OUT.npz`` writes a new file for the next deliberate
change."""

from __future__ import annotations

import math
import os
import sys

import jax
import numpy as np
import pytest
from conftest import users_build

import wetjax as wj

HERE = os.path.dirname(os.path.abspath(__file__))
REFERENCE = os.path.join(HERE, "data", "reference_trajectories.npz")
PILE = os.path.join(HERE, "data", "sedimented_pile_60_seed4.npz")


def _store(out, name, state, records=None):
    out[f"{name}/position"] = np.asarray(state.position)
    out[f"{name}/velocity"] = np.asarray(state.velocity)
    out[f"{name}/derivatives"] = np.asarray(state.derivatives)
    if state.bridges is not None:
        out[f"{name}/bridges"] = np.asarray(state.bridges)
        out[f"{name}/ruptures_per_disk"] = np.asarray(state.ruptures_per_disk)
    out[f"{name}/idx"] = np.asarray(state.neighbors.idx)
    for k, v in state.books._asdict().items():
        out[f"{name}/books/{k}"] = np.asarray(v)
    out[f"{name}/step"] = np.asarray(state.step)
    out[f"{name}/time"] = np.asarray(state.time)
    for k, v in (records or {}).items():
        out[f"{name}/records/{k}"] = np.asarray(v)


def benchmark_system(out, reference):
    radius = reference["bench/packing_radius"]
    n = radius.size
    packing = wj.Particles(reference["bench/packing_position"], radius,
                           (np.arange(n) % 2).astype(np.int32), np.ones(n, bool), None)
    box = wj.PeriodicBox(*map(float, reference["bench/box"]))
    particles = wj.configurations.thermal_velocities(packing, 1.0, seed=0)
    for wet in (False, True):
        for dtype in ("float64", "float32"):
            scene = wj.Scene(box, repulsion="nonlinear_spring",
                             bridges="minimal" if wet else None, dtype=dtype)
            record = wj.Record(("kinetic_energy", "potential_energy")
                               + (("bridges",) if wet else ()), every=500)
            params = wj.Params(dt=1e-4, stiffness=1e3, rupture_separation=0.1)
            s = wj.initial_state(scene, particles, params)
            res = wj.run(scene, s, params, 2000, record)
            _store(out, f"bench_{'wet' if wet else 'dry'}_{dtype}", res.state, res.records)


def demo_piles(out):
    particles, channel = wj.configurations.regular_pile(3)
    for wet in (False, True):
        scene = wj.Scene(channel, bridges="minimal" if wet else None, body_forces=("gravity",))
        record = wj.Record(("center_of_mass",) + (("bridges",) if wet else ()), every=500)
        params = wj.Params(dt=2e-4, gravity=1.0, tilt=math.radians(80.0),
                           rupture_separation=0.1)
        s = wj.initial_state(scene, particles, params)
        res = wj.run(scene, s, params, 2000, record)
        _store(out, f"demo_{'wet' if wet else 'dry'}", res.state, res.records)


def stored_pile(out):
    data = np.load(PILE)
    pile = wj.Particles(data["position"], data["radius"], data["species"], data["mobile"], None)
    channel = wj.Channel(float(data["width"]), cell_height=float(data["cell_height"]))
    scene = wj.Scene(channel, repulsion="hertz", bridges="minimal", body_forces=("gravity",),
                     drag=True, damping=True)
    names = ("center_of_mass", "bridges", "kinetic_energy", "energy_injected",
             "energy_dissipated", "profile_velocity", "profile_stress")
    params = wj.Params(dt=2e-4, gravity=1.0, tilt=math.radians(25.0), rupture_separation=0.05,
                       drag=0.1)
    s = wj.initial_state(scene, pile, params)
    res = wj.run(scene, s, params, 3000, wj.Record(names, every=1000))
    _store(out, "pile_wet_hertz", res.state, res.records)
    tilts = params.replace(tilt=np.radians([10.0, 40.0]))
    res = wj.run(scene, wj.initial_states(scene, pile, tilts), tilts, 2000,
                 wj.Record(names, every=1000))
    _store(out, "pile_batched", res.state, res.records)
    walled = wj.Channel(float(data["width"]), top_wall=float(data["cell_height"]),
                        bottom_wall=True)
    scene = wj.Scene(walled, repulsion="nonlinear_spring", bridges="minimal",
                     integrator="verlet", body_forces=("gravity",))
    s = wj.initial_state(scene, pile, params)
    res = wj.run(scene, s, params, 2000, wj.Record(("total_energy",), every=1000))
    _store(out, "pile_verlet_walls", res.state, res.records)


def driven_gas(out):
    gas, box = wj.configurations.random_box(60, 0.4, seed=3)
    gas = wj.configurations.thermal_velocities(gas, 0.05, seed=4)
    scene = wj.Scene(box, repulsion="nonlinear_spring", bridges="soulie",
                     body_forces=("cosine_drive",))
    params = wj.Params(dt=1e-4, drive_amplitude=0.05, rupture_separation=0.05)
    s = wj.initial_state(scene, gas, params)
    record = wj.Record(("granular_temperature", "profile_velocity"), every=500, profile_axis=0)
    res = wj.run(scene, s, params, 2000, record)
    _store(out, "gas_soulie_drive", res.state, res.records)


def gradient(out):
    particles, channel = wj.configurations.regular_pile(1, per_layer=4)
    smooth = wj.Scene(channel, repulsion="hertz", bridges="minimal_smooth",
                      body_forces=("gravity",))
    p0 = wj.Params(dt=2e-4, gravity=3.0, tilt=math.radians(60), rupture_separation=0.01,
                   rupture_width=1e-3)
    s0 = wj.initial_state(smooth, particles, p0)
    record = wj.Record(("center_of_mass",), every=500)

    def downhill(g, reverse_rules=True):
        _, records = wj.simulate(smooth, s0, p0.replace(gravity=g), 1000, record,
                                 differentiation=wj.REVERSE if reverse_rules else wj.FORWARD)
        return records["center_of_mass"][-1, 0]

    value, grad = jax.value_and_grad(downhill)(3.0)
    out["gradient/value"] = np.asarray(value)
    out["gradient/grad"] = np.asarray(grad)
    out["gradient/jvp"] = np.asarray(jax.jvp(lambda g: downhill(g, False), (3.0,), (1.0,))[1])


@pytest.fixture(scope="module")
def reference():
    return dict(np.load(REFERENCE))


def _compare(out, reference, prefix):
    keys = [k for k in reference if k.startswith(prefix)]
    assert keys and sorted(k for k in out if k.startswith(prefix)) == sorted(keys)
    for k in keys:
        np.testing.assert_array_equal(out[k], reference[k], err_msg=k)
        assert out[k].dtype == reference[k].dtype, k


# each part with the prefixes of the keys it writes
PARTS = (("benchmark system", lambda out, ref: benchmark_system(out, ref), ("bench_",)),
         ("demo piles", lambda out, ref: demo_piles(out), ("demo_",)),
         ("stored pile", lambda out, ref: stored_pile(out), ("pile_",)),
         ("driven gas", lambda out, ref: driven_gas(out), ("gas_",)),
         ("gradient and tangent", lambda out, ref: gradient(out), ("gradient/",)))


@users_build
def test_trajectories_records_and_gradients_are_bit_identical(reference):
    """Every part in one process at users' build (four processes took 26 s more in all than
    one, in the suite), each compared in full; the failure names every part that differs."""
    failures = []
    for name, make, prefixes in PARTS:
        out = {}
        make(out, reference)
        for prefix in prefixes:
            try:
                _compare(out, reference, prefix)
            except AssertionError as err:
                failures.append(f"{name}: {str(err).strip()[:600]}")
    assert not failures, "\n".join(failures)


if __name__ == "__main__":  # write a new reference file (for a deliberate behaviour change)
    wj.enable_float64()
    ref = dict(np.load(REFERENCE))
    result = {k: v for k, v in ref.items() if k.startswith("bench/")}
    for _, make, _ in PARTS:
        make(result, ref)
    import subprocess

    result["commit"] = np.asarray(subprocess.check_output(["git", "rev-parse", "HEAD"],
                                                          text=True).strip())
    np.savez_compressed(sys.argv[1], **result)
