"""Resume after neighbour-list growth: a run stopped after its list grew and resumed from a
checkpoint continues bit for bit like the uninterrupted run, even when the list grows again
after the resume (in-process, through a scene file's job, and in ``run_replicas``).

The scene: a dry column of 36 disks falling onto a floor from a loose lattice; as it packs, the
list grows at steps ~1000 and ~1800 (chunks of 200), one growth in each half of the run. The
growth used to depend on how much the same run call had grown before, which a resumed run
had forgotten (issue 39)."""

import jax
import numpy as np

import wetjax as wj
from wetjax import checkpoint
from wetjax.io import outputs
from wetjax.jobs import job, scenefile

STEPS, HALF, CHUNK = 2400, 1200, 200


def column():
    cols, rows, dy = 3, 12, 1.6
    n = cols * rows
    xs, ys = np.meshgrid(np.arange(cols) * 1.25 + 0.6, np.arange(rows) * dy + 0.6)
    pos = np.stack([xs.ravel(), ys.ravel()], 1)
    pos[:, 0] += 0.1 * np.sin(np.arange(n))
    particles = wj.Particles(pos, np.full(n, 0.5), np.zeros(n, np.int32), np.ones(n, bool),
                             None)
    box = wj.Channel(cols * 1.25, cell_height=rows * dy + 2.0, bottom_wall=True)
    scene = wj.Scene(box, repulsion="hertz", drag=True, body_forces="gravity")
    return particles, box, scene, wj.Params(dt=1e-3, gravity=1.0, drag=0.05)


def _equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _slots(state):
    return state.neighbors.idx.shape[-1]


def test_resume_after_list_growth_is_bit_identical(tmp_path):
    particles, _, scene, params = column()
    s0 = wj.initial_state(scene, particles, params)
    whole = wj.run(scene, s0, params, STEPS, chunk_steps=CHUNK).state
    half = wj.run(scene, s0, params, HALF, chunk_steps=CHUNK).state
    # the case in question: the list grew before the stop and grows again after it
    assert _slots(s0) < _slots(half) < _slots(whole)
    path = str(tmp_path / "ckpt.npz")
    checkpoint.save(path, half)
    resumed = wj.run(scene, checkpoint.load(path, scene), params, STEPS - HALF,
                     chunk_steps=CHUNK).state
    _equal(resumed, whole)


SCENE = """
[scene]
name = "column"

[geometry]
builder = "from_xyz"
path = "{path}"
bottom_wall = true

[forces]
repulsion = "hertz"
drag = true
body_forces = ["gravity"]

[parameters]
dt = 1e-3
gravity = 1.0
drag = 0.05

[[stages]]
name = "fall"
duration = 2.4

[record]
observables = ["kinetic_energy"]
every = 200

[output]
xyz_every = 200
checkpoint_every = 200
"""


def test_scene_file_job_resumed_after_list_growth_is_bit_identical(tmp_path):
    particles, box, scene, params = column()
    xyz = tmp_path / "column.xyz"
    outputs.write_xyz(str(xyz), box, wj.initial_state(scene, particles, params))
    spec = scenefile.loads(SCENE.format(path=xyz))
    whole = job.run_job(spec, str(tmp_path / "whole"), progress=False)
    part = job.run_job(spec, str(tmp_path / "part"), progress=False, max_chunks=HALF // CHUNK)
    assert _slots(part.state) < _slots(whole.state)
    resumed = job.run_job(spec, str(tmp_path / "part"), resume=True, progress=False)
    _equal(resumed.state, whole.state)
    assert (tmp_path / "whole" / "snapshots.xyz").read_text() == (
        tmp_path / "part" / "snapshots.xyz").read_text()


def test_replicas_resumed_after_list_growth_are_bit_identical(tmp_path):
    particles, _, scene, params = column()
    whole = wj.run(scene, wj.initial_state(scene, particles, params), params, STEPS,
                   chunk_steps=CHUNK).state
    folder = tmp_path / "ensemble"
    kw = dict(chunk_steps=CHUNK, processes=1, checkpoint_dir=folder)
    half = wj.run_replicas(scene, particles, params, HALF, **kw)
    assert int(half[0].state.step) == HALF
    resumed = wj.run_replicas(scene, particles, params, STEPS, **kw)
    assert resumed.resumed_from[0] == HALF
    _equal(resumed[0].state, whole)


def test_a_list_that_keeps_overflowing_stops_the_run(monkeypatch):
    """Growth is bounded per chunk: past ``MAX_REGROWTHS`` growths of one chunk the run stops
    with an UnstableRunError carrying the chunk's start (here the bound is set to 0, so the
    column's first growth trips it)."""
    import pytest

    from wetjax.sim import runner

    particles, _, scene, params = column()
    monkeypatch.setattr(runner, "MAX_REGROWTHS", 0)
    s0 = wj.initial_state(scene, particles, params)
    with pytest.raises(wj.UnstableRunError, match="kept overflowing") as err:
        wj.run(scene, s0, params, HALF, chunk_steps=CHUNK)
    assert 0 < int(err.value.last_good_state.step) < HALF
    assert _slots(err.value.last_good_state) == _slots(s0)


def test_a_list_with_spare_capacity_grows_beyond_it():
    """A list allocated with spare slots that overflows later must grow past its capacity, not
    to the (smaller) occupancy of the chunk's start plus a margin, which overflowed again at
    once (a channel flow stopped at t = 3265 that way)."""
    particles, _, scene, params = column()
    s0 = wj.initial_state(scene, particles, params, extra_capacity=1)
    # one chunk: it starts on the loose lattice (two neighbours each) and ends packed
    end = wj.run(scene, s0, params, STEPS, chunk_steps=STEPS).state
    assert _slots(end) > _slots(s0)


def test_a_list_of_every_other_disk_is_not_grown_for_ever(monkeypatch):
    """jax-md caps a list at N - 1 slots; a chunk that overflows (here the cell list: two disks
    thrown together at 16x the guard's dt) asked for a longer list again and again, compiling a
    new program per try until the process ran out of memory mappings and segfaulted (the
    accuracy study's two-disk impacts). The growth stops at the cap and the run ends as unstable,
    with the step where it did."""
    import pytest

    from wetjax.sim import initial

    calls = []
    real = initial.reallocate

    def counted(*args, **kwargs):
        calls.append(1)
        assert len(calls) < 50, "the list is reallocated without end"
        return real(*args, **kwargs)

    monkeypatch.setattr(initial, "reallocate", counted)
    particles = wj.make_particles([[3.0, 4.0], [4.2, 4.0]], 0.5,
                                  velocity=[[5.0, 0.0], [-5.0, 0.0]])
    scene = wj.Scene(wj.PeriodicBox(8.0), repulsion="nonlinear_spring")
    params = wj.Params(dt=1e-4)
    params = params.replace(dt=16 * wj.stability.max_stable_time_step(scene, particles, params))
    s0 = wj.initial_state(scene, particles, params, check_dt=False)
    assert _slots(s0) == 1  # every other disk already
    with pytest.raises(wj.UnstableRunError, match="step 1,"):
        wj.run(scene, s0, params, 400, chunk_steps=100, check_energy=False)
    assert 0 < len(calls) < 50
