"""Scene files, the job runner, its outputs (H5MD, extended XYZ), resume, pictures, the CLI."""

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import jax
import numpy as np
import pytest

import wetjax as wj
from wetjax import cli, job, outputs, render, scenefile
from wetjax.errors import InvalidInputError
from wetjax.sim.runner import Progress

TINY = """
[scene]
name = "tiny"
description = "a four-disk wet layer on a floor, settled then tilted"

[geometry]
builder = "regular_pile"
layers = 1
per_layer = 4

[forces]
bridges = "minimal"
drag = true
body_forces = ["gravity"]

[parameters]
dt = 1e-3
gravity = 1.5
rupture_separation = 0.01

[[stages]]
name = "settle"
duration = 0.4
parameters = { tilt = 0.0, drag = 0.5 }

[[stages]]
name = "tilt"
duration = 0.8
parameters = { tilt_deg = 75.0, drag = 0.0 }

[record]
observables = ["center_of_mass", "bridges", "kinetic_energy"]
every = 100

[output]
xyz_every = 200
checkpoint_every = 200
"""


def tiny():
    return scenefile.loads(TINY)


@pytest.mark.parametrize("name", sorted(cli.examples()))
def test_scene_files_round_trip(name):
    spec = scenefile.load(cli.examples()[name])
    again = scenefile.loads(scenefile.dumps(spec))
    assert again == spec
    assert scenefile.dumps(again) == scenefile.dumps(spec)


def test_scene_file_builds_the_python_objects():
    spec = tiny()
    particles, boundary = spec.build()
    scene = spec.scene(boundary)
    assert scene.wet and scene.drag
    record = spec.recording()
    assert record.observables == ("center_of_mass", "bridges", "kinetic_energy")
    assert record.every == 100
    stages = spec.stage_params()
    assert float(stages[0].tilt) == 0.0 and float(stages[0].drag) == 0.5
    assert float(stages[1].tilt) == pytest.approx(np.radians(75.0))
    assert float(stages[1].gravity) == 1.5  # inherited from [parameters]


def _mutate(text, old, new):
    assert old in text
    return text.replace(old, new, 1)


INVALID = [
    (("[scene]", "[scenery]"), "scenery"),
    (("integrator", None), "scene.integrator"),
    (('name = "tiny"', 'name = 3'), "scene.name"),
    (('builder = "regular_pile"', 'builder = "pyramid"'), "geometry.builder"),
    (("layers = 1", "storeys = 1"), "geometry.storeys"),
    (("layers = 1\n", ""), "geometry.layers"),
    (('bridges = "minimal"', 'bridges = "glue"'), "forces.bridges"),
    (('bridges = "minimal"', 'repulsion = "magic"'), "forces.repulsion"),
    (('body_forces = ["gravity"]', 'body_forces = ["wind"]'), "forces.body_forces"),
    (("drag = true", 'drag = "yes"'), "forces.drag"),
    (("gravity = 1.5", "gravity = -1.5"), "parameters.gravity"),
    (("dt = 1e-3", "dt = 0.0"), "parameters.dt"),
    (("gravity = 1.5", "gravity = nan"), "parameters.gravity"),
    (("gravity = 1.5", "gravitation = 1.5"), "parameters.gravitation"),
    # validated by Params itself (the scene file had its own list, which lacked these two)
    (("gravity = 1.5", "gravity = 1.5\nenergy_scale = -1.0"), "parameters.energy_scale"),
    (("gravity = 1.5", "gravity = 1.5\nsurface_tension = -0.1"), "parameters.surface_tension"),
    (("duration = 0.4", "duration = -1.0"), "stages[0].duration"),
    (("duration = 0.8", "length = 0.8"), "stages[1].length"),
    (("{ tilt_deg = 75.0", "{ tilt_deg = 75.0, tilt = 1.0"), "stages[1].parameters.tilt_deg"),
    (('"kinetic_energy"]', '"happiness"]'), "record.observables"),
    (("every = 100", "every = 0"), "record.every"),
    (("xyz_every = 200", "xyz_every = -5"), "output.xyz_every"),
    (("checkpoint_every = 200", "checkpoint_every = 'often'"), "output.checkpoint_every"),
]


@pytest.mark.parametrize("edit,key", INVALID, ids=[k for _, k in INVALID])
def test_invalid_scene_files_name_the_key(edit, key):
    text = TINY if edit[0] != "integrator" else TINY.replace(
        'description', 'integrator = "rk4"\ndescription')
    if edit[0] != "integrator":
        text = _mutate(text, *edit)
    with pytest.raises(scenefile.SceneFileError) as err:
        scenefile.loads(text)
    assert err.value.key == key, str(err.value)
    assert str(err.value).startswith(key)


def test_scene_file_errors_are_the_api_validators_words():
    """One validation path: the message under the key is what Params / Record / the law
    constructors say for the same value."""
    cases = [
        (("gravity = 1.5", "gravity = -1.5"), lambda: wj.Params(gravity=-1.5)),
        (('"kinetic_energy"]', '"happiness"]'), lambda: wj.Record(("happiness",))),
        (('bridges = "minimal"', 'bridges = "glue"'), lambda: wj.forces.bridge_law("glue")),
    ]
    for edit, direct in cases:
        with pytest.raises(scenefile.SceneFileError) as from_file:
            scenefile.loads(_mutate(TINY, *edit))
        with pytest.raises(InvalidInputError) as from_api:
            obj = direct()
            if isinstance(obj, wj.Params):
                wj.model.parameters.validate_params(obj)
        assert str(from_file.value) == f"{from_file.value.key}: {from_api.value}"


def test_invalid_sweep_and_stage_structure():
    with pytest.raises(scenefile.SceneFileError, match="^stagez"):
        scenefile.loads(TINY.replace("[[stages]]", "[[stagez]]"))
    no_stages = TINY.split("[[stages]]")[0] + "[record]" + TINY.split("[record]")[1]
    with pytest.raises(scenefile.SceneFileError, match="^stages"):
        scenefile.loads(no_stages)
    bad = TINY + '\n[sweep]\nseed = [0, 1]\n'
    with pytest.raises(scenefile.SceneFileError, match="^sweep.seed"):
        scenefile.loads(bad)  # regular_pile takes no seed
    with pytest.raises(scenefile.SceneFileError, match="^sweep.gravity"):
        scenefile.loads(TINY + "\n[sweep]\ngravity = []\n")
    with pytest.raises(scenefile.SceneFileError, match="^<toml>"):
        scenefile.loads(TINY + "\n[[[")


def test_record_profile_axis_and_the_chapter4_example():
    """The driven-box example bins its profiles along x (the cosine flow varies along x; bins
    along y average it away); an axis other than 0 or 1 names the key."""
    spec = scenefile.load(cli.examples()["driven_box"])
    assert spec.recording().profile_axis == 0
    assert spec.geometry["builder"] == "isochoric_packing"
    assert spec.forces["repulsion"] == "nonlinear_spring"
    assert spec.parameters["rupture_separation"] == 0.01
    assert tiny().recording().profile_axis == 1  # the default: along y (piles, channels)
    bad = TINY.replace("[record]", "[record]\nprofile_axis = 2")
    with pytest.raises(scenefile.SceneFileError, match="^record.profile_axis"):
        scenefile.loads(bad)


def _leaves(state):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(state)]


def test_resume_is_bit_identical(tmp_path):
    spec = tiny()
    whole = job.run_job(spec, str(tmp_path / "whole"), progress=False)
    part = job.run_job(spec, str(tmp_path / "part"), progress=False, max_chunks=2)
    assert float(part.state.time) < float(whole.state.time)
    resumed = job.run_job(spec, str(tmp_path / "part"), resume=True, progress=False)
    for a, b in zip(_leaves(whole.state), _leaves(resumed.state), strict=True):
        np.testing.assert_array_equal(a, b)
    with h5py.File(tmp_path / "whole" / "run.h5") as f, \
            h5py.File(tmp_path / "part" / "run.h5") as g:
        for name in ("center_of_mass", "bridges", "kinetic_energy"):
            np.testing.assert_array_equal(f["observables"][name]["value"][()],
                                          g["observables"][name]["value"][()])
            assert f["observables"][name]["step"].shape == (12,)
        np.testing.assert_array_equal(f["particles/all/position/value"][()],
                                      g["particles/all/position/value"][()])
        assert "scene_toml" in f["parameters/wetjax"].attrs
    assert open(tmp_path / "whole" / "snapshots.xyz").read() == open(
        tmp_path / "part" / "snapshots.xyz").read()


def test_killed_run_resumes_from_its_last_checkpoint(tmp_path):
    text = TINY.replace("duration = 0.8", "duration = 6.0")
    scene_path = tmp_path / "tiny.toml"
    scene_path.write_text(text)
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "wetjax", "run", str(scene_path), "--out",
                             str(out), "--quiet"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ckpt = out / "checkpoint.npz"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if ckpt.exists() and wj.checkpoint.metadata(str(ckpt))["global_step"] >= 1000:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    stopped_at = wj.checkpoint.metadata(str(ckpt))["global_step"]
    assert 1000 <= stopped_at < 6400
    spec = scenefile.loads(text)
    resumed = job.run_job(spec, str(out), resume=True, progress=False)
    whole = job.run_job(spec, str(tmp_path / "whole"), progress=False)
    for a, b in zip(_leaves(whole.state), _leaves(resumed.state), strict=True):
        np.testing.assert_array_equal(a, b)


def test_extended_xyz_parses_back_with_the_counts_written(tmp_path):
    spec = tiny()
    res = job.run_job(spec, str(tmp_path), progress=False)
    frames = outputs.read_xyz(str(tmp_path / "snapshots.xyz"))
    assert len(frames) == 7  # steps 0, 200, 400, ..., 1200
    assert float(frames[0]["info"]["Time"]) == 0.0
    last = frames[-1]
    state = res.state
    assert len(last["radius"]) == state.n == 8
    np.testing.assert_array_equal(last["bridges"], np.asarray(state.bridges).sum(1))
    np.testing.assert_array_equal(last["mobile"], np.asarray(state.mobile))
    np.testing.assert_allclose(last["position"], np.asarray(state.position), rtol=1e-11)
    assert last["info"]["pbc"] == "T F F"
    assert float(last["info"]["Time"]) == pytest.approx(float(state.time))
    assert last["info"]["Properties"].startswith("species:S:1:pos:R:3:radius:R:1")


@pytest.mark.parametrize("scene", ["monodisperse_pile", "bidisperse_box"])
def test_ase_reads_the_extended_xyz(tmp_path, scene):
    """Positions, velocities, radii and disk types round-trip through ase.io.read, for a
    monodisperse pile and a bidisperse periodic box; Time reads as a float."""
    ase_io = pytest.importorskip("ase.io")
    if scene == "monodisperse_pile":
        res = job.run_job(tiny(), str(tmp_path), progress=False)
        state, pbc = res.state, [True, False, False]
    else:
        particles, box = wj.configurations.random_box(30, 0.4, seed=2)
        particles = wj.configurations.thermal_velocities(particles, 0.3, seed=1)
        s = wj.Scene(box, repulsion="hertz")
        state = wj.run(s, wj.initial_state(s, particles, wj.Params(dt=1e-3)), wj.Params(dt=1e-3),
                       60).state
        outputs.write_xyz(str(tmp_path / "snapshots.xyz"), box, state)
        pbc = [True, True, False]
    frames = ase_io.read(str(tmp_path / "snapshots.xyz"), index=":")
    last = frames[-1]
    assert len(last) == state.n
    np.testing.assert_allclose(last.positions[:, :2], np.asarray(state.position), rtol=1e-11)
    np.testing.assert_allclose(last.get_velocities()[:, :2], np.asarray(state.velocity),
                               rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(last.arrays["radius"], np.asarray(state.radius))
    np.testing.assert_array_equal(last.arrays["type"], np.asarray(state.species))
    assert set(last.get_chemical_symbols()) == {"X"}  # no element pretends to be a disk
    assert isinstance(last.info["Time"], float)
    assert float(last.info["Time"]) == pytest.approx(float(state.time))
    assert last.pbc.tolist() == pbc
    if scene == "bidisperse_box":
        assert set(np.asarray(state.species).tolist()) == {0, 1}


def test_sweep_runs_as_one_batch(tmp_path):
    spec = scenefile.loads(TINY + "\n[sweep]\ngravity = [0.5, 6.0]\n")
    res = job.run_job(spec, str(tmp_path), progress=False)
    assert res.state.derivatives.shape[0] == 2
    com = res.records["center_of_mass"][:, -1, 0] - res.records["center_of_mass"][:, 0, 0]
    assert com[1] > 10 * abs(com[0])  # the strong pull tears the layer off its floor
    frames = outputs.read_xyz(str(tmp_path / "snapshots_1.xyz"))
    assert len(frames) == 7
    assert frames[0]["info"]["replica"] == "1" and frames[0]["info"]["parameters"] == \
        "gravity=6"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["replica_parameters"] == [{"replica": 0, "gravity": 0.5},
                                             {"replica": 1, "gravity": 6.0}]
    with h5py.File(tmp_path / "run.h5") as f:
        assert f["particles/replica_1"].attrs["parameters"] == "gravity=6"
        assert f["h5md/modules/units"].attrs["version"].tolist() == [1, 0]
        assert f["observables/kinetic_energy/value"].attrs["unit"] == "fLB d"
        assert f["observables/center_of_mass/value"].attrs["unit"] == "d"
        assert "unit" not in f["observables/bridges/value"].attrs  # a count
        assert f["particles/replica_0/velocity/value"].attrs["unit"] == "d t0-1"
        assert f["particles/replica_0/position/time"].attrs["unit"] == "t0"
        assert f["particles/replica_0/position/step"][0] == 0  # the frame at t = 0
    # --force over the sweep's folder: the sweep's files go (from the folder's manifest),
    # a file wetjax did not write stays
    (tmp_path / "notes.txt").write_text("mine")
    job.run_job(tiny(), str(tmp_path), force=True, progress=False)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert "snapshots_0.xyz" not in names and "snapshots_1.xyz" not in names
    assert "snapshots.xyz" in names and (tmp_path / "notes.txt").read_text() == "mine"
    assert set(names) - {"notes.txt"} == set(job.job_files(str(tmp_path)))


def test_snapshot_colours_count_the_disks():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    particles, channel = wj.configurations.regular_pile(2, per_layer=4)
    # two disks lifted off: no bridge, red; the other mobile ones touch and are bridged
    pos = np.asarray(particles.position).copy()
    pos[-2:, 1] += 3.0
    particles = particles._replace(position=pos)
    scene = wj.Scene(channel, bridges="minimal", body_forces="gravity")
    state = wj.initial_state(scene, particles, wj.Params(dt=5e-4, gravity=0.0))
    fig, ax = plt.subplots()
    render.draw(ax, scene, state)
    faces = ax.collections[0].get_facecolors()[:state.n]  # the disks; periodic images follow
    from matplotlib.colors import to_rgba

    def count(c):
        return int(np.sum(np.all(np.isclose(faces, to_rgba(c)), axis=1)))

    assert count(render.IMMOBILE) == 4
    assert count(render.UNBRIDGED) == 2
    assert count(render.BRIDGED) == 6
    assert render.color_counts(scene, state) == {"bridged": 6, "unbridged": 2, "immobile": 4}
    plt.close(fig)


def test_movie_and_profiles(tmp_path, monkeypatch, capsys):
    spec = scenefile.loads(TINY.replace('"kinetic_energy"]',
                                        '"kinetic_energy", "profile_velocity"]'))
    job.run_job(spec, str(tmp_path), progress=False)

    def rebuild(*args):
        raise AssertionError("render rebuilt the geometry instead of reading boundary.json")

    monkeypatch.setattr(job, "boundary_and_particles", rebuild)
    assert cli.main(["render", str(tmp_path), "--gif", "--profiles"]) == 0
    # --mp4 without ffmpeg: refused before anything is written
    before = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
    monkeypatch.setattr(cli.shutil, "which", lambda name: None)
    assert cli.main(["render", str(tmp_path), "--mp4"]) == 2
    assert "ffmpeg" in capsys.readouterr().err
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()} == before
    assert {"movie.gif", "profiles.png", "snapshot.png"} <= set(job.job_files(str(tmp_path)))
    from PIL import Image

    gif = Image.open(tmp_path / "movie.gif")
    assert gif.n_frames == 7
    assert (tmp_path / "profiles.png").stat().st_size > 0


def test_cli_reports_bad_files_and_quiet_progress(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.replace("gravity = 1.5", "gravity = -1"))
    assert cli.main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "parameters.gravity" in capsys.readouterr().err
    assert cli.main(["examples"]) == 0
    assert "wet_pile" in capsys.readouterr().out
    with pytest.raises(InvalidInputError):
        cli._scene_path("no_such_example")
    # progress bars only on interactive terminals (pytest captures stderr: not a tty)
    assert not Progress(True, 10, 5).enabled and not Progress(False, 10, 5).enabled


def test_resume_cuts_outputs_written_after_the_last_checkpoint(tmp_path):
    spec = scenefile.loads(TINY.replace("checkpoint_every = 200", "checkpoint_every = 400"))
    whole = tmp_path / "whole"
    part = tmp_path / "part"
    job.run_job(spec, str(whole), progress=False)
    job.run_job(spec, str(part), progress=False, max_chunks=3)  # 600 steps, checkpoint at 400
    job.run_job(spec, str(part), resume=True, progress=False)
    with h5py.File(whole / "run.h5") as f, h5py.File(part / "run.h5") as g:
        for name in ("center_of_mass", "bridges", "kinetic_energy"):
            np.testing.assert_array_equal(f["observables"][name]["step"][()],
                                          g["observables"][name]["step"][()])
            np.testing.assert_array_equal(f["observables"][name]["value"][()],
                                          g["observables"][name]["value"][()])
        np.testing.assert_array_equal(f["particles/all/position/value"][()],
                                      g["particles/all/position/value"][()])
    assert (whole / "snapshots.xyz").read_text() == (part / "snapshots.xyz").read_text()
