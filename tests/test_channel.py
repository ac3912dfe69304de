"""The inclined channel of chapter 3: the walled sedimented channel builder, the wall's and the
floor's momentum books, and a tilt ramp that flips a wet pile from solid to fluid."""

import math

import jax
import numpy as np
import pytest

import wetjax as wj
from wetjax.errors import InvalidInputError

TIMES = (2.0, 12.0, 16.0)  # a shortened Table 2.1 (the test pile is 30 disks)


@pytest.fixture(scope="module")
def walled_pile():
    return wj.protocols.sedimented_pile(30, width=9.0, seed=1, times=TIMES, dt=5e-4,
                                        top_wall=8.0, bottom_wall=True)


def test_walled_sedimented_channel(walled_pile):
    particles, channel = walled_pile
    assert channel.top_wall == 8.0 and channel.bottom_wall
    y = np.asarray(particles.position)[:, 1]
    r = np.asarray(particles.radius)
    assert np.all(y + r < channel.top_wall)  # no disk above the wall, none touching it
    assert np.all(y - r > -1e-2)  # the floor rests on the bottom wall (load overlaps ~1e-3)
    scene = wj.Scene(channel, bridges="minimal", body_forces="gravity")
    wj.initial_state(scene, particles, wj.Params(dt=5e-4, gravity=1.0))
    # a wall that would cut the pile is refused, naming the height the pile reaches
    with pytest.raises(InvalidInputError, match="cuts the sedimented pile"):
        wj.protocols.sedimented_pile(30, width=9.0, seed=1, times=TIMES, dt=5e-4, top_wall=2.0)
    with pytest.raises(InvalidInputError, match="top_wall"):
        wj.protocols.sedimented_pile(30, width=9.0, top_wall=-1.0)
    # and a disk placed above a wall is refused before anything compiles
    pos = np.asarray(particles.position).copy()
    k = int(np.flatnonzero(particles.mobile)[0])
    pos[k, 1] = channel.top_wall + 0.5
    moved = wj.Particles(pos, particles.radius, particles.species, particles.mobile, None)
    with pytest.raises(InvalidInputError, match=f"disk {k} .*above the top wall"):
        wj.initial_state(scene, moved, wj.Params(dt=5e-4))


def test_wall_pressure_equals_the_stress_under_the_wall():
    """A dry elastic gas between a floor of immobile disks and the top wall, no gravity: the
    momentum flux through every height is the force per length on the wall, so the time
    average of S_yy (kinetic + static, eq. 1.2) in the bulk bins equals the wall pressure."""
    width, height = 9.0, 9.0
    floor_r = 0.5
    fx = np.arange(9) * 1.0 + 0.5
    floor = np.stack([fx, np.full(9, floor_r)], -1)
    rng = np.random.default_rng(3)
    gas = []
    while len(gas) < 24:
        p = np.array([rng.random() * width, 1.6 + rng.random() * (height - 2.2)])
        d = np.array(gas) - p if gas else np.zeros((0, 2))
        if len(gas):
            d[:, 0] -= width * np.round(d[:, 0] / width)
        if not len(gas) or np.min(np.sum(d * d, 1)) > 1.1**2:
            gas.append(p)
    pos = np.concatenate([floor, np.array(gas)])
    n = len(pos)
    radius = np.full(n, 0.5)
    mobile = np.arange(n) >= 9
    particles = wj.configurations.thermal_velocities(
        wj.Particles(pos, radius, np.zeros(n, int), mobile, None), 2.0, seed=2)
    channel = wj.Channel(width, top_wall=height)
    scene = wj.Scene(channel, repulsion="hertz")
    params = wj.Params(dt=2e-3)
    state = wj.initial_state(scene, particles, params)
    state = wj.run(scene, state, params, 2000).state  # relax the start
    avg = wj.Average(("wall_pressure", "floor_force", "profile_stress"), sample_every=5,
                     window=40000, blocks=8, bins=wj.Bins(axis=1, width=2.0))
    a = wj.run(scene, state, params, 40000, average=avg).averages
    wall = float(a.mean["wall_pressure"][0])
    stress = a.mean["profile_stress"][0]  # (bins, part, a, b)
    err = a.error["profile_stress"][0]
    s_yy = stress[:, 0, 1, 1] + stress[:, 1, 1, 1]
    e_yy = np.hypot(err[:, 0, 1, 1], err[:, 1, 1, 1])
    bulk = slice(1, 4)  # bins 2-8 (away from the floor's bumps and the wall's contact layer)
    assert wall > 0.1
    mean = np.average(s_yy[bulk], weights=1 / e_yy[bulk] ** 2)
    error = 1 / np.sqrt(np.sum(1 / e_yy[bulk] ** 2))
    assert abs(mean - wall) < 4 * error + 0.03 * wall, (mean, error, wall)
    # the floor carries the same push downward: force per length on the mobile disks is +P
    floor_y = float(a.mean["floor_force"][0][1])
    assert floor_y == pytest.approx(wall, rel=0.1)


def test_floor_force_carries_the_weight_of_a_resting_tilted_pile(walled_pile):
    particles, channel = walled_pile
    # drag damps the elastic ringing of the tilted pile (b = 0 would leave it oscillating);
    # floor_force takes the drag out of the books
    scene = wj.Scene(channel, bridges="minimal", body_forces="gravity", drag=True)
    tilt = math.radians(10.0)
    params = wj.Params(dt=5e-4, gravity=0.3, tilt=tilt, drag=0.5)
    state = wj.initial_state(scene, particles, params)
    state = wj.run(scene, state, params, 10000).state
    avg = wj.Average(("floor_force", "downhill_velocity"), sample_every=10, window=4000)
    a = wj.run(scene, state, params, 4000, average=avg).averages
    mobile = np.asarray(particles.mobile)
    weight = float(np.sum(np.pi * np.asarray(particles.radius)[mobile] ** 2)) * 0.3
    fx, fy = a.mean["floor_force"][0] * channel.width
    assert abs(a.mean["downhill_velocity"][0]) < 1e-3  # it rests
    # the floor holds the weight: uphill along x, up along y (the wall is not touched)
    assert fx == pytest.approx(-weight * math.sin(tilt), rel=0.02)
    assert fy == pytest.approx(weight * math.cos(tilt), rel=0.02)


def test_tilt_ramp_flips_the_walled_channel_from_solid_to_fluid(walled_pile):
    particles, channel = walled_pile
    scene = wj.Scene(channel, bridges="minimal", body_forces="gravity")
    params = wj.Params(dt=5e-4, gravity=1.0)
    state = wj.initial_state(scene, particles, params)
    avg = wj.Average(("downhill_velocity", "rupture_rate"), sample_every=10, window=2000,
                     blocks=4)
    ramp = wj.ramp(scene, state, params, "tilt_deg", [5.0, 60.0], 4000, avg, "channel")
    assert list(ramp.fluid) == [False, True]
    assert ramp.transitions() == [(5.0, 60.0)]


@pytest.mark.parametrize("wall", ["soft", "specular", "bounce_back"])
def test_top_wall_kinds(wall):
    """A fast disk thrown at the top wall (kinetic energy 200, of which 128 normal to the wall,
    above the soft wall's barrier at full overlap, A R^2.5 / 1.5 = 67 for R = 0.4): the soft
    wall lets its centre pass the wall line before throwing it back; the kinematic walls
    reflect it at contact (specular: v_y reversed; bounce-back: v reversed), kinetic energy
    unchanged."""
    floor = np.stack([np.arange(6) + 0.5, np.full(6, 0.5)], -1)
    pos = np.concatenate([floor, [[3.0, 5.0], [1.0, 3.0]]])
    radius = np.array([0.5] * 6 + [0.4, 0.4])
    mobile = np.arange(8) >= 6
    speed = math.sqrt(2 * 200.0 / (math.pi * 0.4**2))
    velocity = np.zeros((8, 2))
    velocity[6] = [0.6 * speed, 0.8 * speed]
    particles = wj.Particles(pos, radius, np.zeros(8, int), mobile, velocity)
    channel = wj.Channel(6.0, top_wall=7.0, wall=wall)
    scene = wj.Scene(channel, repulsion="nonlinear_spring")
    params = wj.Params(dt=5e-5)
    state = wj.initial_state(scene, particles, params)
    steps = int(round(0.15 / params.dt))  # the disk reaches the wall after ~0.07
    rec = wj.run(scene, state, params, steps,
                 wj.Record(("kinetic_energy", "center_of_mass"), every=20))
    # the other mobile disk floats at y = 3, so the thrown one is at 2 y_com - 3
    top = float(np.max(2 * np.asarray(rec["center_of_mass"])[:, 1] - 3.0))
    v = np.asarray(rec.state.velocity)[6]
    if wall == "soft":
        assert top > 7.0 and v[1] < 0  # its centre passed the wall line, then it came back
        return
    assert top < 7.0 - 0.4 + speed * params.dt and v[1] < 0
    assert v[0] == pytest.approx((1 if wall == "specular" else -1) * 0.6 * speed, rel=1e-9)
    assert v[1] == pytest.approx(-0.8 * speed, rel=1e-9)
    ke = np.asarray(rec["kinetic_energy"])
    assert np.allclose(ke, 200.0, rtol=1e-9)
    with pytest.raises(InvalidInputError, match="kinematic wall"):
        wj.run(scene, state, params, 1000,
               average=wj.Average(("wall_pressure",), sample_every=10, window=1000))


def test_unknown_wall_kind_is_refused():
    with pytest.raises(InvalidInputError, match="Channel.wall must be one of"):
        wj.Channel(6.0, top_wall=7.0, wall="sticky")


def test_channel_flow_books_of_a_pile_at_rest(walled_pile):
    """studies.channel.flow on a wet pile tilted below its yield: the floor takes the whole
    downhill weight (floor_share ~ 1), nothing accelerates, nothing leaves the channel."""
    from wetjax.studies import channel as ch

    particles, channel = walled_pile
    params = wj.Params(dt=5e-4, gravity=0.3, tilt=math.radians(5.0))
    f = ch.flow(ch.scene(channel), particles, params, 6.0, window_time=2.0, extra=ch.PROFILES)
    assert f.time.shape == (3,) and f.floor_share.shape == (3,) and f.acceleration.shape == (2,)
    # the profiled flow: one bin per mean diameter up to the top wall, the channel's stress
    bins = int(round(channel.top_wall))
    assert f.mean["profile_area_fraction"].shape[:2] == (3, bins)
    assert f.mean["profile_stress"].shape == (3, bins, 2, 2, 2)
    s = f.mean["stress"]
    np.testing.assert_allclose(s, f.mean["stress_kinetic"] + f.mean["stress_static"],
                               rtol=1e-9, atol=1e-12)
    assert f.outside == 0
    assert np.all(np.abs(f.mean["downhill_velocity"]) < 0.05)
    # the tilt rings the undamped pile: the floor's share oscillates about 1
    assert float(np.mean(f.floor_share)) == pytest.approx(1.0, abs=0.15)
    # f_R / N = m g sin(theta) <v_x> / (f_LB S_c)
    assert ch.balance_needed(0.8, 1.0, math.radians(30), 2.0) == pytest.approx(80.0)
    with pytest.raises(InvalidInputError, match="top wall"):
        ch.scene(wj.Channel(9.0))


def test_gradient_through_a_kinematic_wall():
    """Reverse mode goes through the reflection (the split layout of the Gear stack): the
    gradient of the final height of a disk bounced off a specular wall with respect to gravity
    matches a central finite difference."""
    import jax

    floor = np.stack([np.arange(6) + 0.5, np.full(6, 0.5)], -1)
    pos = np.concatenate([floor, [[3.0, 5.0], [1.0, 3.0]]])
    radius = np.array([0.5] * 6 + [0.4, 0.4])
    mobile = np.arange(8) >= 6
    velocity = np.zeros((8, 2))
    velocity[6] = [1.0, 6.0]
    particles = wj.Particles(pos, radius, np.zeros(8, int), mobile, velocity)
    scene = wj.Scene(wj.Channel(6.0, top_wall=7.0, wall="specular"), repulsion="hertz",
                     body_forces="gravity")
    params = wj.Params(dt=1e-3, gravity=1.0)
    state = wj.initial_state(scene, particles, params)
    record = wj.Record(("center_of_mass",), every=400)

    def height(g):
        _, rec = wj.simulate(scene, state, params.replace(gravity=g), 400, record)
        return rec["center_of_mass"][-1, 1]

    grad = float(jax.grad(height)(1.0))
    h = 1e-4
    fd = (float(height(1.0 + h)) - float(height(1.0 - h))) / (2 * h)
    assert grad == pytest.approx(fd, rel=1e-5)
    # the disk did bounce: it went up at 6, and the wall turned it
    assert float(height(1.0)) < 5.0


def test_deep_contacts_and_escapes_are_counted():
    """The barrier-crossing count (touching pairs closer than half their contact distance, over
    all touching pairs) and the escape counter (mobile disks below y = 0 or above the top wall)
    on a constructed channel: pair (0, 1) is deep, pair (2, 3) shallow, disk 4 under the floor
    line (a start above the top wall is refused, so the top is covered by the wall's tests)."""
    pos = [[2.0, 2.0], [2.4, 2.0], [5.0, 2.0], [5.9, 2.0], [7.5, -1.0]]
    particles = wj.make_particles(pos, 0.5)
    box = wj.Channel(10.0, cell_height=6.0)
    scene = wj.Scene(box, repulsion="hertz")
    params = wj.Params(dt=1e-7)
    state = wj.initial_state(scene, particles, params, max_overlap=None, check_dt=False)
    average = wj.Average(("deep_contact_fraction", "disks_outside"), sample_every=1, window=4,
                         blocks=2)
    res = wj.run(scene, state, params, 4, average=average, check_energy=False)
    assert res.averages.mean["deep_contact_fraction"][0] == pytest.approx(0.5)
    assert res.averages.mean["disks_outside"][0] == 1.0


@pytest.mark.parametrize("wall", ["specular", "bounce_back"])
def test_kinematic_wall_makes_no_energy(wall):
    """A hot dense layer under a kinematic top wall (four layers of six disks, T = 30, the wall
    0.1 above the top row, A = 1e4): disks rising into the wall are pushed by those beneath, and
    the total energy stays put (turning a disk back where it is: 6e-4 over t = 2; mirroring it
    below the wall, as an earlier rule did, deepened its contacts and made +4.5 %)."""
    pile, channel = wj.configurations.regular_pile(4, per_layer=6, top_wall=4.6)
    channel = wj.Channel(channel.width, top_wall=4.6, wall=wall)
    pile = wj.configurations.thermal_velocities(pile, 30.0, seed=3)
    scene = wj.Scene(channel, repulsion="nonlinear_spring")
    params = wj.Params(dt=1e-4, stiffness=1e4)
    state = wj.initial_state(scene, pile, params)
    e0 = float(wj.observables.total_energy(scene, state, params))
    res = wj.run(scene, state, params, 20000, wj.Record(("total_energy",), every=1000))
    e = np.asarray(res["total_energy"])
    assert abs(e[-1] - e0) / e0 < 3e-3


def test_books_closure_of_a_hot_channel(walled_pile):
    """studies.channel.books_closure: a hot wet channel (T = 20) under the specular wall closes
    its energy books to a small fraction of the rupture dissipation, and the closure's rates
    agree with the run's own books."""
    from wetjax.studies import channel as ch

    particles, channel = walled_pile
    hot = wj.configurations.thermal_velocities(particles, 20.0, seed=2)
    box = wj.Channel(channel.width, top_wall=channel.top_wall, bottom_wall=True, wall="specular")
    params = wj.Params(dt=1e-4, gravity=0.3, tilt=math.radians(30.0), stiffness=1e4)
    c = ch.books_closure(ch.scene(box), hot, params, 0.5, records=10)
    assert c.points == 10 and c.ruptures_rate > 0
    assert c.dissipated_rate == pytest.approx(0.01 * c.ruptures_rate, rel=1e-9)
    assert abs(c.gap_rate) < 0.05 * c.dissipated_rate
    with pytest.raises(InvalidInputError, match="records >= 3"):
        ch.books_closure(ch.scene(box), hot, params, 0.5, records=2)


def test_tilt_loop_protocol_on_a_tiny_channel(walled_pile, tmp_path):
    """studies.channel.loop (Fig. 3.14's protocol): the tilt steps up from rest until the
    channel flows, then down from there until it is solid; the brackets name the plateaus
    around each flip, V_x is read per plateau. A drag (b = 2) stands in for the long dwell a
    frictionless flow needs to stop, so the loop closes in t = 12."""
    from wetjax.studies import channel as ch

    particles, channel = walled_pile
    box = wj.Channel(channel.width, top_wall=channel.top_wall, bottom_wall=True,
                     wall="specular")
    scene = wj.Scene(box, bridges="minimal", drag=True, body_forces=("gravity",))
    params = wj.Params(dt=5e-4, gravity=3.0, tilt=0.1, rupture_separation=0.01, drag=2.0)
    seen = []
    res = ch.loop(scene, particles, params, "tilt_deg", [1.0, 15.0, 50.0], 10.0, 3.0,
                  window_time=1.0, on_plateau=lambda leg, k, partial: seen.append((leg, k)))
    assert res.up_values.tolist() == [1.0, 15.0] and res.up_fluid.tolist() == [False, True]
    assert res.down_values.tolist() == [5.0] and res.down_fluid.tolist() == [False]
    assert tuple(res.fluidize) == (1.0, 15.0) and tuple(res.solidify) == (5.0, 15.0)
    assert seen == [("first", 0), ("first", 1), ("back", 0)]
    # the flowing plateau moves downhill, the solid ones do not (the criterion's 0.05)
    assert res.up_velocity[1] > 0.05 and abs(res.up_velocity[0]) < 0.05
    assert abs(res.down_velocity[0]) < 0.05 and res.up_velocity_error[1] > 0
    # the books behind each V_x: the last window's means of every channel quantity
    mean, error = res.plateau_means("up")
    np.testing.assert_array_equal(mean["downhill_velocity"], res.up_velocity)
    np.testing.assert_array_equal(error["downhill_velocity"], res.up_velocity_error)
    assert mean["granular_temperature"].shape == (2,) and mean["floor_force"].shape == (2, 2)
    assert mean["granular_temperature"][1] > mean["granular_temperature"][0] >= 0
    assert res.plateau_means("down")[0]["rupture_rate"].shape == (1,)
    with pytest.raises(InvalidInputError, match="leg must be"):
        res.plateau_means("back")
    with pytest.raises(InvalidInputError, match="down_step must be > 0"):
        ch.loop(scene, particles, params, "tilt_deg", [1.0], 0.0, 3.0)

    # the same loop with a checkpoint, killed after its first plateau, then run again: it
    # resumes from the stored state and ends bit for bit where the uninterrupted loop did
    class Killed(Exception):
        pass

    def kill_after_first(leg, k, partial):
        if (leg, k) == ("first", 0):
            raise Killed

    path = str(tmp_path / "loop.npz")
    args = (scene, particles, params, "tilt_deg", [1.0, 15.0, 50.0], 10.0, 3.0)
    with pytest.raises(Killed):
        ch.loop(*args, window_time=1.0, on_plateau=kill_after_first, checkpoint=path)
    assert (tmp_path / "loop.first.npz").exists() and not (tmp_path / "loop.back.npz").exists()
    again = []
    resumed = ch.loop(*args, window_time=1.0, checkpoint=path,
                      on_plateau=lambda leg, k, partial: again.append((leg, k)))
    assert again == seen  # the stored plateau is shown again, then the rest runs
    for name in ("up_values", "up_fluid", "up_velocity", "up_velocity_error", "down_values",
                 "down_fluid", "down_velocity", "down_velocity_error"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(res, name))
    for a, b in zip(jax.tree_util.tree_leaves(resumed.loop.back.state),
                    jax.tree_util.tree_leaves(res.loop.back.state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # a finished loop run again only reads its checkpoints; another loop's are refused
    assert ch.loop(*args, window_time=1.0, checkpoint=path).solidify == res.solidify
    with pytest.raises(InvalidInputError, match="holds another ramp .*dwell_steps"):
        ch.loop(*args[:-1], 4.0, window_time=1.0, checkpoint=path)


def test_bridge_statistics_of_a_hot_channel(walled_pile):
    """studies.channel.bridge_statistics (Fig. 3.13): N_LB sampled every step of a hot wet
    channel -- a normalized distribution whose mean and variance are its moments, an
    autocorrelation that starts at 1 and decays, a correlation time in steps."""
    from wetjax.studies import channel as ch

    particles, channel = walled_pile
    hot = wj.configurations.thermal_velocities(particles, 5.0, seed=2)
    box = wj.Channel(channel.width, top_wall=channel.top_wall, bottom_wall=True, wall="specular")
    scene = ch.scene(box)
    params = wj.Params(dt=2e-4, gravity=0.3, tilt=math.radians(30.0))
    state = wj.initial_state(scene, hot, params)
    b = ch.bridge_statistics(scene, state, params, 0.5, max_count=64, max_lag=10)
    assert b.samples == 2500 and b.counts.sum() == pytest.approx(1.0)
    assert b.mean == pytest.approx(float(np.sum(b.values * b.counts)))
    assert b.variance > 0 and b.fano == pytest.approx(b.variance / b.mean)
    assert b.autocorrelation[0] == pytest.approx(1.0) and b.autocorrelation[-1] < 1.0
    assert 0.0 <= b.poisson_distance <= 1.0
    with pytest.raises(InvalidInputError, match="max_count"):
        ch.bridge_statistics(scene, state, params, 0.05, max_count=2)


def test_bridge_census_counts_pairs_once_and_those_to_the_floor(walled_pile):
    """studies.channel.bridge_census: the pile at rest, counted from the pair mask by hand (a
    pair once, a bridge to the floor where one end is immobile); a dry state is refused."""
    from wetjax.studies import channel as ch

    particles, channel = walled_pile
    box = wj.Channel(channel.width, top_wall=channel.top_wall, bottom_wall=True,
                     wall="specular")
    params = wj.Params(dt=5e-4, gravity=0.3, tilt=math.radians(30.0))
    state = wj.initial_state(ch.scene(box), particles, params)
    census = ch.bridge_census(state)
    mobile = np.asarray(particles.mobile)
    pos, rad = np.asarray(particles.position), np.asarray(particles.radius)
    pairs = floor = 0
    for i in range(len(pos)):  # bridges form at contact: the resting pile's touching pairs
        for j in range(i + 1, len(pos)):
            d = pos[i] - pos[j]
            d[0] -= channel.width * np.round(d[0] / channel.width)
            if np.hypot(*d) < rad[i] + rad[j] and (mobile[i] or mobile[j]):
                pairs += 1
                floor += mobile[i] != mobile[j]
    assert census.total == pairs and census.to_floor == floor and 0 < floor < pairs
    dry = wj.initial_state(wj.Scene(box, body_forces="gravity"), particles, params)
    with pytest.raises(InvalidInputError, match="needs a wet state"):
        ch.bridge_census(dry)


def test_heterogeneity_and_switching_on_synthetic_series():
    """Eq. 3.6's Delta rho counts only the bulk (not the layering at a wall); the plug's
    switching: a square wave switches at its edges with equal stays (coefficient of variation
    0), a telegraph signal with random stays has a coefficient of variation near 1."""
    from wetjax.studies import channel as ch

    phi = np.full(12, 0.3)
    phi[0], phi[-1] = 0.9, 0.0  # wall layers, ignored with the default margin of 2
    phi[5] = 0.5
    assert ch.heterogeneity(phi, 12.0) == pytest.approx(0.2)
    assert ch.heterogeneity(phi, 12.0, margin=0.0) == pytest.approx(0.9)
    assert ch.heterogeneity(np.stack([phi, phi]), 12.0).shape == (2,)
    with pytest.raises(InvalidInputError, match="bulk bins"):
        ch.heterogeneity(phi, 4.0)
    t = np.arange(400.0)
    square = np.where((t // 50) % 2 == 0, 1.0, -1.0)
    sw = ch.switching(t, square, low=-0.5, high=0.5)
    assert sw.switches.tolist() == [50.0 * k for k in range(1, 8)]
    assert sw.dwell_cv == pytest.approx(0.0) and sw.high_fraction == pytest.approx(0.5, abs=0.01)
    rng = np.random.default_rng(0)
    stays = rng.exponential(20.0, 400).round() + 1
    telegraph = np.repeat(np.where(np.arange(400) % 2 == 0, 1.0, -1.0), stays.astype(int))
    tel = ch.switching(np.arange(len(telegraph), dtype=float), telegraph, low=-0.5, high=0.5)
    assert len(tel.switches) == 399 and tel.dwell_cv == pytest.approx(1.0, abs=0.15)
    with pytest.raises(InvalidInputError, match="low < high"):
        ch.switching(t, square, low=1.0, high=1.0)


def test_flow_continues_from_a_given_state(walled_pile):
    """studies.channel.flow(start=...) runs from the state it is given: from the resting
    pile's own initial state it is the default run bit for bit; on_chunk sees every chunk;
    a continued flow has no tilt ramp."""
    from wetjax.studies import channel as ch

    particles, channel = walled_pile
    scene = ch.scene(channel)
    params = wj.Params(dt=5e-4, gravity=0.3, tilt=math.radians(20.0))
    seen = []
    a = ch.flow(scene, particles, params, 2.0, window_time=1.0)
    b = ch.flow(scene, particles, params, 2.0, window_time=1.0,
                start=wj.initial_state(scene, particles, params),
                on_chunk=lambda state, records: seen.append(float(state.time)))
    for q in a.mean:
        np.testing.assert_array_equal(a.mean[q], b.mean[q])
    assert seen and seen[-1] == pytest.approx(2.0)
    with pytest.raises(InvalidInputError, match="no tilt ramp"):
        ch.flow(scene, particles, params, 2.0, start=wj.initial_state(scene, particles, params),
                ramp_time=1.0)


def _thrown_disk():
    """The fast disk of test_top_wall_kinds over its floor (6 floor disks, 2 mobile)."""
    floor = np.stack([np.arange(6) + 0.5, np.full(6, 0.5)], -1)
    pos = np.concatenate([floor, [[3.0, 5.0], [1.0, 3.0]]])
    radius = np.array([0.5] * 6 + [0.4, 0.4])
    speed = math.sqrt(2 * 200.0 / (math.pi * 0.4**2))
    velocity = np.zeros((8, 2))
    velocity[6] = [0.6 * speed, 0.8 * speed]
    return wj.Particles(pos, radius, np.zeros(8, int), np.arange(8) >= 6, velocity)


@pytest.mark.parametrize("wall", ["soft", "specular"])
def test_a_traced_wall_height_is_the_static_one_bit_for_bit(wall):
    """Params.top_wall_shift moves the top wall inside the compiled program: a channel built at
    H = 8 and shifted by -1 runs as the channel built at H = 7 (same cell list), bit for bit,
    and a vmapped batch of shifts (-1, 0) is the two static channels, so channel heights run
    as one batch."""
    import jax

    def static(height):
        return wj.Scene(wj.Channel(6.0, top_wall=height, cell_height=8.0, wall=wall),
                        repulsion="nonlinear_spring")

    traced = static(8.0)
    particles = _thrown_disk()
    params = wj.Params(dt=5e-5)
    record = wj.Record(("kinetic_energy", "center_of_mass"), every=100)
    steps = 3000  # the disk reaches the wall at t ~ 0.07 and is thrown back

    def run(scene, p):
        return wj.run(scene, wj.initial_state(scene, particles, p), p, steps, record)

    def same(a, b):
        paths = jax.tree_util.tree_flatten_with_path(a)[0]
        for (path, x), y in zip(paths, jax.tree_util.tree_leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y),
                                          err_msg=jax.tree_util.keystr(path))

    low, high = run(static(7.0), params), run(static(8.0), params)
    shifted = run(traced, params.replace(top_wall_shift=-1.0))
    same(shifted.state, low.state)
    np.testing.assert_array_equal(shifted["center_of_mass"], low["center_of_mass"])
    # the wall mattered: the two heights part
    assert not np.array_equal(low["center_of_mass"], high["center_of_mass"])
    batch = params.replace(top_wall_shift=np.array([-1.0, 0.0]))
    both = wj.run(traced, wj.initial_states(traced, particles, batch), batch, steps, record)
    for k, alone in enumerate((low, high)):
        # the trajectory and its energy books bit for bit; the list's bookkeeping (where it was
        # last rebuilt, how often) follows the batch, which rebuilds every replica's list when
        # one needs it
        one = jax.tree_util.tree_map(lambda x, k=k: x[k], both.state)
        same((one.position, one.velocity, one.derivatives, one.time,
              one.books._replace(rebuilds=0)),
             (alone.state.position, alone.state.velocity, alone.state.derivatives,
              alone.state.time, alone.state.books._replace(rebuilds=0)))
        np.testing.assert_array_equal(both["kinetic_energy"][k], alone["kinetic_energy"])
        np.testing.assert_array_equal(both["center_of_mass"][k], alone["center_of_mass"])


def test_a_wall_shift_that_cannot_work_is_refused():
    channel = wj.Channel(6.0, top_wall=8.0)
    scene = wj.Scene(channel, repulsion="nonlinear_spring")
    particles = _thrown_disk()
    with pytest.raises(InvalidInputError, match="must be <= 0"):
        wj.initial_state(scene, particles, wj.Params(dt=5e-5, top_wall_shift=0.5))
    with pytest.raises(InvalidInputError, match="below the top of the disks"):
        wj.initial_state(scene, particles, wj.Params(dt=5e-5, top_wall_shift=-2.7))
    gas, box = wj.configurations.random_box(10, 0.3, seed=1)
    with pytest.raises(InvalidInputError, match="has none"):
        wj.initial_state(wj.Scene(box), gas, wj.Params(top_wall_shift=-1.0))
