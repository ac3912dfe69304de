"""The measurement layer: time averages in the compiled loop against host averages of per-sample
records, profile sums against global values, x/y symmetry, histograms, steady-state and phase
criteria, ramps (Python and scene-file stages, resumed bit-identically), bad input."""

import math

import numpy as np
import pytest

import wetjax as wj
from wetjax import theory, yielding
from wetjax.errors import InvalidInputError
from wetjax.io import outputs
from wetjax.jobs import job, scenefile
from wetjax.studies import configurations, steady
from wetjax.studies.configurations import random_box, thermal_velocities

wj.enable_float64()

SE, WINDOW, BLOCKS, STEPS = 5, 200, 4, 600
BINS = wj.Bins(axis=0, centered=True)


def driven_box(n=40, phi=0.4, seed=1, F0=0.05):
    particles, box = random_box(n, phi, seed=seed)
    scene = wj.Scene(box, bridges="minimal", body_forces=("cosine_drive",))
    params = wj.Params(dt=5e-4, drive_amplitude=F0)
    return scene, particles, params


def highest_disk(scene, state, params):
    """A quantity the package does not define: the highest disk's x and y (a user's own)."""
    import jax.numpy as jnp

    return jnp.max(state.position, axis=0)


@pytest.fixture(scope="module")
def wet_run():
    scene, particles, params = driven_box()
    particles = thermal_velocities(particles, 0.05, seed=2)
    state = wj.initial_state(scene, particles, params)
    avg = wj.Average(("kinetic_energy", "bridges", "profile_velocity", "profile_temperature",
                      "profile_area_fraction", "profile_stress", "stress_static", "delta_vy",
                      "center_of_mass_velocity", "granular_temperature", "profile_count"),
                     sample_every=SE, window=WINDOW, blocks=BLOCKS, bins=BINS,
                     histograms=(wj.Histogram("bridges_per_disk"),
                                 wj.Histogram("repulsive_force", 10, (0.0, 0.02)),
                                 wj.Histogram("bridge_separation", 5, (-0.01, 0.01)),
                                 wj.Histogram("bridges_vs_area_fraction", 5, (0.0, 1.0)),
                                 wj.Histogram("strongest_force_position")),
                     functions=(wj.Observable("highest", highest_disk),))
    record = wj.Record(("kinetic_energy", "bridges", "position", "velocity", "stress_static"),
                       every=SE, functions={"highest": highest_disk})
    # chunks of 150 steps: windows of 200 straddle chunk ends, so host block merging is tested
    res = wj.run(scene, state, params, STEPS, record, chunk_steps=150, average=avg)
    return scene, res


def _windows(series):
    """Host (mean, block standard error, std) per window of per-sample records."""
    per_w = WINDOW // SE
    out = []
    for w in range(STEPS // WINDOW):
        x = np.asarray(series[w * per_w:(w + 1) * per_w], float)
        blocks = x.reshape(BLOCKS, -1, *x.shape[1:]).mean(axis=1)
        out.append((x.mean(0), blocks.std(0, ddof=1) / math.sqrt(BLOCKS), x.std(0)))
    return out


def test_window_averages_equal_host_averages_of_records(wet_run):
    scene, res = wet_run
    a = res.averages
    assert a.windows == 3
    # a user's function: recorded per sample, averaged with error and std like a built-in
    np.testing.assert_array_equal(res.records["highest"],
                                  np.max(res.records["position"], axis=1))
    for name in ("kinetic_energy", "bridges", "stress_static", "highest"):
        for w, (mean, err, std) in enumerate(_windows(res.records[name])):
            np.testing.assert_allclose(a.mean[name][w], mean, rtol=1e-11, atol=1e-14)
            np.testing.assert_allclose(a.error[name][w], err, rtol=1e-8, atol=1e-14)
            if name != "stress_static":
                np.testing.assert_allclose(a.std[name][w], std, rtol=1e-7, atol=1e-12)
    # profiles: host binning of the recorded positions and velocities, ratios of averages
    pos, vel = res.records["position"], res.records["velocity"]
    width = scene.boundary.width
    nb = BINS.count(scene.boundary)
    bw = width / nb
    r = np.asarray(res.state.radius)
    m = np.pi * r**2
    per_w = WINDOW // SE
    for w in range(3):
        sl = slice(w * per_w, (w + 1) * per_w)
        x = np.mod(pos[sl, :, 0], width)
        b = np.clip(np.floor(np.mod(x + 0.5 * bw, width) / bw).astype(int), 0, nb - 1)
        mom = np.zeros((nb, 2))
        mass = np.zeros(nb)
        e2 = np.zeros(nb)
        count = np.zeros(nb)
        for t in range(b.shape[0]):
            np.add.at(mom, b[t], m[:, None] * vel[sl][t])
            np.add.at(mass, b[t], m)
            np.add.at(e2, b[t], m * np.sum(vel[sl][t] ** 2, -1))
            np.add.at(count, b[t], 1.0)
        np.testing.assert_allclose(a.mean["profile_velocity"][w], mom / mass[:, None],
                                   rtol=1e-10, atol=1e-13)
        temp = 0.5 * (e2 - np.sum(mom**2, -1) / mass) / count
        np.testing.assert_allclose(a.mean["profile_temperature"][w], temp, rtol=1e-9,
                                   atol=1e-13)
        # eq. 4.2: bins of one bin width centred on x = 0 (= L) and on x = L/2
        vy = vel[sl][..., 1]
        near_edge = np.minimum(x, width - x) < 0.5 * bw
        near_centre = np.abs(x - 0.5 * width) < 0.5 * bw
        dv = (np.sum(m * vy * near_edge) / np.sum(m * near_edge)
              - np.sum(m * vy * near_centre) / np.sum(m * near_centre))
        np.testing.assert_allclose(a.mean["delta_vy"][w], dv, rtol=1e-10, atol=1e-13)
    assert BINS.centers(scene.boundary)[0] == 0.0


def test_profile_sums_equal_global_values(wet_run):
    scene, res = wet_run
    a = res.averages
    box = scene.boundary
    bin_area = BINS.bin_area(box)
    r = np.asarray(res.state.radius)
    total_area = np.sum(np.pi * r**2)
    mass_bins = a.mean["profile_area_fraction"][..., 0] * bin_area  # mass = area
    np.testing.assert_allclose(mass_bins.sum(-1), total_area, rtol=1e-12)
    np.testing.assert_allclose(a.mean["profile_area_fraction"][..., 1:].sum(-1),
                               a.mean["profile_area_fraction"][..., 0], rtol=1e-12)
    np.testing.assert_allclose(a.mean["profile_count"].sum(-1), len(r), rtol=1e-12)
    momentum = np.sum(a.mean["profile_velocity"] * mass_bins[..., None], axis=-2)
    np.testing.assert_allclose(momentum, a.mean["center_of_mass_velocity"] * total_area,
                               rtol=1e-9, atol=1e-12)
    static = a.mean["profile_stress"][:, :, 1].sum(1) * bin_area
    np.testing.assert_allclose(static, a.mean["stress_static"] * box.area, rtol=1e-9,
                               atol=1e-12)
    # kinetic parts relative to each bin's mean flow sum to at most the global one about the
    # global mean flow (the bins' mean flows take out the profile's share)
    kin_bins = np.trace(a.mean["profile_stress"][:, :, 0], axis1=-2, axis2=-1).sum(1) * bin_area
    temperature_total = a.mean["granular_temperature"] * len(r) * 2
    assert np.all(kin_bins <= temperature_total * (1 + 1e-12))


def test_histograms_count_every_disk_and_pair_once(wet_run):
    scene, res = wet_run
    a = res.averages
    n = len(np.asarray(res.state.radius))
    np.testing.assert_allclose(a.mean["histogram_bridges_per_disk"].sum(-1), n, rtol=1e-12)
    np.testing.assert_allclose(a.mean["histogram_bridges_vs_area_fraction"].sum((-2, -1)), n,
                               rtol=1e-12)
    hist = a.mean["histogram_bridge_separation"].sum(-1)
    np.testing.assert_allclose(hist, a.mean["bridges"], rtol=1e-12)
    # overlapping pairs counted on the host from the recorded positions
    pos = res.records["position"]
    r = np.asarray(res.state.radius)
    L = scene.boundary.width
    per_w = WINDOW // SE
    for w in range(3):
        counts = []
        for t in range(w * per_w, (w + 1) * per_w):
            d = pos[t][:, None] - pos[t][None]
            d -= L * np.round(d / L)
            dist = np.sqrt(np.sum(d * d, -1))
            iu = np.triu_indices(len(r), 1)
            counts.append(np.sum(dist[iu] < (r[:, None] + r[None])[iu]))
        # every overlapping pair lands in a bin or in the outside count
        inside = a.mean["histogram_repulsive_force"][w].sum()
        assert inside <= np.mean(counts) + 1e-12
    assert np.all(a.mean["histogram_strongest_force_position"].sum(-1) <= 1 + 1e-12)
    p, edges = a.distribution("histogram_bridges_per_disk")
    assert p.sum() == pytest.approx(1.0)


def test_x_and_y_profiles_of_a_mirrored_state_agree():
    particles, box = random_box(30, 0.35, seed=4)
    particles = thermal_velocities(particles, 0.1, seed=5)
    mirrored = wj.Particles(particles.position[:, ::-1].copy(), particles.radius,
                            particles.species, particles.mobile,
                            velocity=particles.velocity[:, ::-1].copy())
    scene = wj.Scene(box, bridges="minimal")
    params = wj.Params(dt=5e-4)
    names = ("profile_velocity", "profile_area_fraction", "profile_temperature",
             "profile_bridges")
    out = []
    for p, axis in ((particles, 0), (mirrored, 1)):
        avg = wj.Average(names, sample_every=5, window=40, blocks=2, bins=wj.Bins(axis=axis))
        out.append(wj.run(scene, wj.initial_state(scene, p, params), params, 40,
                          average=avg).averages)
    x, y = out
    np.testing.assert_allclose(x.mean["profile_velocity"], y.mean["profile_velocity"][..., ::-1],
                               rtol=1e-8, atol=1e-10)
    for name in names[1:]:
        np.testing.assert_allclose(x.mean[name], y.mean[name], rtol=1e-8, atol=1e-10)


def test_batched_average_equals_replica_by_replica_and_replicate_keeps_bridges():
    scene, particles, params = driven_box(n=30, phi=0.4, seed=3)
    state = wj.initial_state(scene, particles, params)
    state = wj.run(scene, state, params, 100).state  # an evolved state
    avg = wj.Average(("delta_vy", "kinetic_energy", "profile_velocity"), sample_every=5,
                     window=100, blocks=2, bins=BINS,
                     autocorrelation=wj.Autocorrelation("bridges", 4))
    amplitudes = np.array([0.02, 0.08])
    batch = wj.replicate(scene, state, 2)
    np.testing.assert_array_equal(np.asarray(batch.bridges[1]), np.asarray(state.bridges))
    streamed = []
    both = wj.run(scene, batch, params.replace(drive_amplitude=amplitudes), 200,
                  average=avg, chunk_steps=100, on_window=streamed.append).averages
    assert [w.windows for w in streamed] == [1, 1]  # each chunk finished one window
    np.testing.assert_array_equal(streamed[1].mean["delta_vy"][:, 0], both.mean["delta_vy"][:, 1])
    assert both.mean["profile_velocity"].shape[:2] == (2, 2)
    for k, F0 in enumerate(amplitudes):
        one = wj.run(scene, state, params.replace(drive_amplitude=float(F0)), 200,
                     average=avg).averages
        for name in one.mean:
            np.testing.assert_allclose(both.mean[name][k], one.mean[name], rtol=1e-9,
                                       atol=1e-12)
            np.testing.assert_allclose(both.error[name][k], one.error[name], rtol=1e-6,
                                       atol=1e-12)
    # states of different runs form a batch too (one common list capacity)
    other = wj.run(scene, state, params, 50).state
    pair = wj.replicate(scene, [state, other])
    assert pair.batched and pair.neighbors.idx.shape[0] == 2


def test_drift_detector_on_synthetic_series():
    rng = np.random.default_rng(0)
    t = np.arange(10.0)
    err = np.full(10, 0.1)
    flat = 1.0 + 0.1 * rng.standard_normal(10)
    assert steady.drift_test(t, flat, err).steady
    drifting = 1.0 + 0.05 * t + 0.1 * rng.standard_normal(10)
    verdict = steady.drift_test(t, drifting, err)
    assert not verdict.steady and verdict.slope == pytest.approx(0.05, abs=0.03)


def _crystal(nx=8, ny=8):
    h = math.sqrt(3) / 2
    pos = np.array([[i + 0.5 * (j % 2) + 0.25, (j + 0.5) * h] for j in range(ny)
                    for i in range(nx)])
    n = len(pos)
    return (wj.Particles(pos, np.full(n, 0.5), np.zeros(n, int), np.ones(n, bool)),
            wj.PeriodicBox(float(nx), ny * h))


def test_driven_box_criterion_on_a_solid_and_a_fluid():
    avg = wj.Average(("delta_vy", "rupture_rate"), sample_every=10, window=1000, blocks=5,
                     bins=wj.Bins(axis=0, centered=True))
    # solid: a bridged crystal under a weak drive moves as a rigid body
    particles, box = _crystal()
    scene = wj.Scene(box, bridges="minimal", body_forces=("cosine_drive",))
    params = wj.Params(dt=5e-4, drive_amplitude=5e-3)
    res = wj.run(scene, wj.initial_state(scene, particles, params), params, 2000, average=avg)
    assert not wj.phase(res.averages, "driven_box").any()
    # fluid: a dilute wet gas under a strong drive shears
    scene, particles, params = driven_box(F0=0.5)
    res = wj.run(scene, wj.initial_state(scene, particles, params), params, 2000, average=avg)
    a = res.averages
    assert wj.phase(a, "driven_box", window=-1)
    assert abs(a.mean["delta_vy"][-1]) > 0.05


def test_gravity_ramp_of_a_regular_pile_flips_inside_the_bisection_bracket():
    particles, channel = configurations.regular_pile(1)
    scene = wj.Scene(channel, bridges="minimal", drag=True, body_forces="gravity")
    tilt = math.radians(70.0)
    g_c = theory.critical_gravity(1, tilt, theory.critical_angle(0.5, 0.125), math.pi / 4)
    params = wj.Params(dt=1e-3, drag=0.5, tilt=tilt, rupture_separation=0.01)
    bis = yielding.bisect_threshold(scene, particles, params, "gravity", 0.85 * g_c, 1.2 * g_c,
                                    t_end=4.0, tolerance=0.05, points=2)
    state = wj.initial_state(scene, particles, params.replace(gravity=0.9 * g_c))
    avg = wj.Average(("downhill_velocity",), sample_every=10, window=2000, blocks=5)
    values = g_c * np.array([0.9, 0.95, 1.0, 1.05, 1.1])
    r = wj.ramp(scene, state, params, "gravity", values, 4000, avg, "channel")
    (before, after), = r.transitions()
    assert not r.fluid[0] and r.fluid[-1]
    assert before <= bis.high and after >= bis.low, (before, after, bis)


RAMP_TOML = """
[scene]
name = "ramp_test"
[geometry]
builder = "random_box"
n = 30
area_fraction = 0.4
seed = 1
[forces]
bridges = "minimal"
body_forces = ["cosine_drive"]
[parameters]
dt = 5e-4
drive_amplitude = 0.02
[[stages]]
name = "settle"
duration = 0.1
[[stages]]
name = "ramp up"
ramp = {parameter = "drive_amplitude", start = 0.02, stop = 0.06, step = 0.02}
dwell = 0.25
[average]
quantities = ["delta_vy", "profile_velocity", "kinetic_energy"]
sample_every = 10
window = 250
blocks = 5
bins = {axis = 0, centered = true}
histograms = [{quantity = "bridges_per_disk"}]
stages = ["ramp up"]
[output]
checkpoint_every = 100
"""


def test_ramp_stage_in_a_scene_file_resumes_bit_identically(tmp_path):
    spec = scenefile.loads(RAMP_TOML)
    assert [s.name for s in spec.stages][1:] == [
        "ramp up [drive_amplitude=0.02]", "ramp up [drive_amplitude=0.04]",
        "ramp up [drive_amplitude=0.06]"]
    assert scenefile.loads(scenefile.dumps(spec)) == spec
    whole = job.run_job(spec, str(tmp_path / "whole"), progress=False)
    # interrupted in the middle of a plateau's window (chunks of 100 steps, windows of 250)
    job.run_job(spec, str(tmp_path / "cut"), progress=False, max_chunks=5)
    resumed = job.run_job(spec, str(tmp_path / "cut"), progress=False, resume=True)
    a = outputs.read_averages(str(tmp_path / "whole" / "run.h5"))
    b = outputs.read_averages(str(tmp_path / "cut" / "run.h5"))
    assert set(a) == {"delta_vy", "profile_velocity", "kinetic_energy",
                      "histogram_bridges_per_disk"}
    assert len(a["delta_vy"]["mean"]) == 6  # 3 plateaus x 2 windows
    for name in a:
        np.testing.assert_array_equal(a[name]["mean"], b[name]["mean"])
        np.testing.assert_array_equal(a[name]["error"], b[name]["error"])
        np.testing.assert_array_equal(a[name]["time"], b[name]["time"])
    assert a["profile_velocity"]["bin_axis"] == "x"
    np.testing.assert_array_equal(np.asarray(whole.state.derivatives),
                                  np.asarray(resumed.state.derivatives))
    from wetjax import cli
    assert cli.main(["render", str(tmp_path / "whole"), "--profiles"]) == 0
    assert (tmp_path / "whole" / "averaged_profiles.png").stat().st_size > 10_000


def test_user_functions_are_checked_like_built_in_quantities():
    """Observable names: identifiers, not a built-in name, not twice; callables only; a
    function that reads bridges (wet_only) is refused in a dry scene."""
    with pytest.raises(InvalidInputError, match="built-in"):
        wj.Average(functions={"kinetic_energy": highest_disk})
    with pytest.raises(InvalidInputError, match="built-in"):
        wj.Record(functions={"time": highest_disk})
    with pytest.raises(InvalidInputError, match="twice"):
        wj.Average(functions=(highest_disk, wj.Observable("highest_disk", highest_disk)))
    with pytest.raises(InvalidInputError, match="identifier"):
        wj.Observable("a b", highest_disk)
    with pytest.raises(InvalidInputError, match="callable"):
        wj.Observable("x", 3.0)
    assert wj.Record(functions=highest_disk).functions[0].name == "highest_disk"
    dry = wj.Scene(wj.PeriodicBox(5.0, 5.0))
    wet_only = wj.Observable("bridged", lambda sc, st, p: 0.0, wet_only=True)
    with pytest.raises(InvalidInputError, match="bridged"):
        wj.Record(functions=(wet_only,)).check(dry)
    with pytest.raises(InvalidInputError, match="bridged"):
        wj.Average(functions=(wet_only,), window=20, blocks=2).check(dry)


def test_bad_input_is_refused_before_compiling():
    scene, particles, params = driven_box()
    state = wj.initial_state(scene, particles, params)
    bad = [
        (lambda: wj.run(scene, state, params, 100, average=wj.Average(("kinetic_energy",),
                                                                       window=200)), "longer"),
        (lambda: wj.Average(("kinetic_energy",), sample_every=0), "sample_every"),
        (lambda: wj.Average(("kinetic_energy",), sample_every=7, window=100), "multiple"),
        (lambda: wj.Average(("nonsense",)), "unknown quantity"),
        (lambda: wj.Average(("kinetic_energy",), blocks=1), "blocks"),
        (lambda: wj.Histogram("repulsive_force", range=(0, 1)), "bins"),
        (lambda: wj.Histogram("repulsive_force", 10, (1.0, -1.0)), "hi > lo"),
        (lambda: wj.Histogram("nonsense", 3, (0, 1)), "unknown histogram"),
        (lambda: wj.Bins(axis=2), "axis"),
        (lambda: wj.ramp_values(0.0, 1.0, 0.0), "step != 0"),
        (lambda: wj.ramp_values(0.0, 1.0, -0.1), "sign"),
        (lambda: wj.ramp_values(0.009, 0.0089, 2e-4), "sign"),
        (lambda: wj.ramp(scene, state, params, "viscosity", [1.0], 200,
                         wj.Average(("delta_vy",), window=200, bins=BINS), "driven_box"),
         "not a Params field"),
        (lambda: wj.ramp(scene, state, params, "capillary_force", [1.0, -1.0], 200,
                         wj.Average(("delta_vy",), window=200, bins=BINS), "driven_box"),
         "plateau 1"),
        (lambda: wj.run(scene, state, params, 200,
                        average=wj.Average(("delta_vy",), window=200)), "Bins(axis=0)"),
    ]
    for make, words in bad:
        with pytest.raises(InvalidInputError, match=words.replace("(", r"\(").replace(
                ")", r"\)")):
            make()
    # y profiles of a channel with a free top: no height to bin over
    particles, channel = configurations.regular_pile(1)
    pile = wj.Scene(channel, bridges="minimal", drag=True, body_forces="gravity")
    pile_params = wj.Params(dt=5e-4, gravity=0.1, drag=0.5)
    pile_state = wj.initial_state(pile, particles, pile_params)
    with pytest.raises(InvalidInputError, match="extent"):
        wj.run(pile, pile_state, pile_params, 100,
               average=wj.Average(("profile_velocity",), window=100))
    # a dry scene refuses bridge quantities
    dry = wj.Scene(scene.boundary)
    with pytest.raises(InvalidInputError, match="wet scene"):
        wj.Average(("bridges",), window=100).check(dry)
    # scene files name the key
    for text, key in (
            (RAMP_TOML.replace("step = 0.02}", "step = 0.0}"), "stages[1].ramp"),
            (RAMP_TOML.replace('parameter = "drive_amplitude"', 'parameter = "nonsense"'),
             "stages[1].ramp.parameter"),
            (RAMP_TOML.replace("window = 250", "window = 255"), "average"),
            (RAMP_TOML.replace('"kinetic_energy"]', '"kinetic"]'), "average"),
            (RAMP_TOML.replace('stages = ["ramp up"]', 'stages = ["nope"]'), "average.stages"),
            (RAMP_TOML.replace("window = 250", "window = 1000"), "stages[1]")):
        with pytest.raises(scenefile.SceneFileError) as info:
            job.validate(scenefile.loads(text))
        assert info.value.key.startswith(key), (info.value.key, key)


def test_y_profiles_of_a_walled_channel_and_drift_subtraction_in_float32():
    particles, channel = configurations.regular_pile(2)
    walled = wj.Channel(channel.width, top_wall=8.0)
    scene = wj.Scene(walled, bridges="minimal", drag=True, body_forces="gravity",
                     dtype="float32")
    params = wj.Params(dt=5e-4, gravity=0.5, drag=0.5, tilt=0.5)
    avg = wj.Average(("profile_count", "profile_velocity", "profile_area_fraction",
                      "center_of_mass_velocity"), sample_every=5, window=100, blocks=2,
                     bins=wj.Bins(axis=1, subtract_drift=True))
    res = wj.run(scene, wj.initial_state(scene, particles, params), params, 100, average=avg)
    a = res.averages
    np.testing.assert_allclose(a.centers, np.arange(8) + 0.5)  # 0 .. top wall, one per diameter
    assert a.mean["profile_count"].sum() == pytest.approx(np.sum(particles.mobile))
    # relative to the centre of mass, the mobile disks carry no momentum
    mass = a.mean["profile_area_fraction"][0, :, 0] * wj.Bins(axis=1).bin_area(walled)
    v = np.nan_to_num(a.mean["profile_velocity"][0])
    assert np.abs(np.sum(mass[:, None] * v, axis=0)).max() < 1e-5
    assert np.abs(a.mean["center_of_mass_velocity"][0, 0]) > 1e-4  # the pile does move


def test_batched_ramps_equal_ramps_one_by_one():
    """Two seeds, each with its own ramp (a 2-D value array), in one vmapped program."""
    scene, p0, params = driven_box(n=30, seed=3)
    p1, _ = random_box(30, 0.4, seed=3)  # same box; the second seed below
    p1 = thermal_velocities(p1, 0.05, seed=9)
    values = np.array([[0.08, 0.02], [0.04, 0.06]])  # plateau x replica: one down, one up
    avg = wj.Average(("delta_vy", "kinetic_energy"), sample_every=5, window=100, blocks=2,
                     bins=BINS)
    batch = wj.initial_states(scene, [p0, p1], params)
    both = wj.ramp(scene, batch, params, "drive_amplitude", values, 200, avg, "driven_box")
    assert both.fluid.shape == (2, 2) and len(both.transitions()) == 2
    for k, p in enumerate((p0, p1)):
        one = wj.ramp(scene, wj.initial_state(scene, p, params), params, "drive_amplitude",
                      values[:, k], 200, avg, "driven_box")
        for plateau in range(2):
            np.testing.assert_allclose(both.averages[plateau].mean["delta_vy"][k],
                                       one.averages[plateau].mean["delta_vy"], rtol=1e-9,
                                       atol=1e-12)
        np.testing.assert_array_equal(both.fluid[:, k], one.fluid)


def test_drift_test_widens_its_error_for_correlated_windows():
    """drift_test(correlated=True): windows whose fluctuations outlast a window (an AR(1)
    series, lag-1 correlation 0.8, no trend) get an error widened by ~sqrt((1+r)/(1-r)) = 3,
    so a trendless slow fluctuation is not read as a drift as often; white noise is left
    nearly alone."""
    from wetjax.studies.steady import ar1_inflation, drift_test

    rng = np.random.default_rng(0)
    t = np.arange(40.0)
    false_drifts = {False: 0, True: 0}
    for _ in range(200):
        x = np.zeros(40)
        for k in range(1, 40):
            x[k] = 0.8 * x[k - 1] + rng.normal()
        for corr in (False, True):
            false_drifts[corr] += not drift_test(t, 10 + x, np.zeros(40), correlated=corr).steady
    # independent-window errors call a drift in 83 of 200 trendless series, the AR(1) widening
    # in 26 (its r, estimated from 40 windows, is biased low: still above the nominal 5 %)
    assert false_drifts[False] > 60 and false_drifts[True] < 30
    white = rng.normal(size=(200, 40))
    assert 0.95 < float(np.median(ar1_inflation(white))) < 1.1


class _StopAfter(wj.StageHooks):
    """Stops the plan after ``chunks`` chunks and remembers where it stood (a user's hooks)."""

    def __init__(self, chunks=None):
        self.chunks, self.seen, self.where, self.windows = chunks, 0, None, None

    def stage_started(self, index, state, done, averager):
        self.origin = int(state.step) - done
        if averager is not None and self.windows is not None:
            averager.restore(self.windows)

    def chunk_done(self, index, state, records, averager):
        self.seen += 1
        self.where = (index, int(state.step) - self.origin)
        if averager is not None:
            self.windows = averager.pack()
        return self.chunks is not None and self.seen >= self.chunks


def test_stage_plan_stopped_by_a_hook_resumes_inside_an_averaged_stage_bit_identically():
    """run_stages: a plan (a preparation, then a measured stage with other parameters) run in
    one go, and run stopped by a hook in the measured stage's middle, then continued from there
    with start=(stage, done) and the open windows restored: same final state bit for bit, same
    window averages."""
    scene, particles, params = driven_box(F0=0.02)
    state = wj.initial_state(scene, particles, params)
    avg = wj.Average(("kinetic_energy", "bridges"), sample_every=SE, window=WINDOW, blocks=BLOCKS)
    plan = [wj.Stage(300, params), wj.Stage(STEPS, params.replace(drive_amplitude=0.05), avg)]
    whole = wj.run_stages(scene, state, plan, chunk_steps=150)
    hooks = _StopAfter(chunks=3)  # 2 chunks of the preparation, 1 of the measurement
    part = wj.run_stages(scene, state, plan, chunk_steps=150, hooks=hooks)
    assert hooks.where == (1, 150) and int(part.state.step) == 450
    rest = _StopAfter()
    rest.windows = hooks.windows
    end = wj.run_stages(scene, part.state, plan, chunk_steps=150, hooks=rest, start=hooks.where)
    assert int(end.state.step) == int(whole.state.step) == 900
    np.testing.assert_array_equal(np.asarray(end.state.derivatives),
                                  np.asarray(whole.state.derivatives))
    np.testing.assert_array_equal(np.asarray(end.state.bridges), np.asarray(whole.state.bridges))
    assert end.averages.windows == whole.averages.windows == STEPS // WINDOW
    for name in ("kinetic_energy", "bridges"):
        np.testing.assert_array_equal(end.averages.mean[name], whole.averages.mean[name])
    with pytest.raises(InvalidInputError, match="a stage is"):
        wj.run_stages(scene, state, [(300, params, avg, "x")])
