"""Nothing lost, nothing silently wrong: what a job does with folders, outputs, checkpoints and
failures, and what it refuses (each test fails on the behaviour before the fix)."""

from __future__ import annotations

import os

import h5py
import numpy as np
import pytest
from test_tool import TINY

import wetjax as wj
from wetjax import checkpoint, cli, job, scenefile
from wetjax.errors import InvalidInputError


def tiny(text=TINY):
    return scenefile.loads(text)


# ----------------------------------------------------------------------------- folders and files


def test_a_folder_with_another_run_is_refused_unless_forced(tmp_path, capsys):
    out = tmp_path / "A"
    job.run_job(tiny(), str(out), progress=False)
    other = tiny(TINY.replace('name = "tiny"', 'name = "other"'))
    before = (out / "run.h5").read_bytes()
    with pytest.raises(InvalidInputError, match="not empty"):
        job.run_job(other, str(out), progress=False)
    assert (out / "run.h5").read_bytes() == before  # untouched
    path = tmp_path / "other.toml"
    path.write_text(scenefile.dumps(other))
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    assert "--force" in capsys.readouterr().err
    assert cli.main(["run", str(path), "--out", str(out), "--quiet", "--force"]) == 0
    assert 'name = "other"' in (out / "scene.toml").read_text()


def test_examples_write_refuses_to_overwrite_an_edited_copy(tmp_path, capsys):
    assert cli.main(["examples", "wet_pile", "--write", str(tmp_path)]) == 0
    copy = tmp_path / "wet_pile.toml"
    copy.write_text(copy.read_text() + "\n# my edit\n")
    assert cli.main(["examples", "wet_pile", "--write", str(tmp_path)]) == 2
    assert "my edit" in copy.read_text()
    assert "--force" in capsys.readouterr().err
    assert cli.main(["examples", "wet_pile", "--write", str(tmp_path), "--force"]) == 0
    assert "my edit" not in copy.read_text()


def test_a_refused_run_leaves_no_empty_folder(tmp_path):
    out = tmp_path / "never"
    bad = TINY.replace("layers = 1", "layers = 1\ngap = -3.0")
    with pytest.raises(InvalidInputError):
        job.run_job(tiny(bad), str(out), progress=False)
    assert not out.exists()


# ----------------------------------------------------------------------------- resume


def _interrupted(tmp_path, chunks=3):
    spec = tiny(TINY.replace("checkpoint_every = 200", "checkpoint_every = 400"))
    out = tmp_path / "part"
    job.run_job(spec, str(out), progress=False, max_chunks=chunks)
    return spec, out


def test_resume_refuses_a_missing_or_shortened_output(tmp_path):
    spec, out = _interrupted(tmp_path)
    (out / "run.h5").rename(out / "moved.h5")
    with pytest.raises(InvalidInputError, match="run.h5 is missing"):
        job.run_job(spec, str(out), resume=True, progress=False)
    (out / "moved.h5").rename(out / "run.h5")
    xyz = out / "snapshots.xyz"
    text = xyz.read_text()
    xyz.write_text(text[: len(text) // 3])
    with pytest.raises(InvalidInputError, match="snapshots.xyz is"):
        job.run_job(spec, str(out), resume=True, progress=False)
    assert "\x00" not in xyz.read_text()  # never padded
    with h5py.File(out / "run.h5", "a") as f:
        f["observables/kinetic_energy/step"].resize(1, axis=0)
    xyz.write_text(text)
    with pytest.raises(InvalidInputError, match="holds 1 rows of observables/kinetic_energy"):
        job.run_job(spec, str(out), resume=True, progress=False)


def test_a_damaged_checkpoint_falls_back_to_the_previous_one(tmp_path):
    spec, out = _interrupted(tmp_path, chunks=5)  # checkpoints at 400 (kept) and 800
    whole = job.run_job(spec, str(tmp_path / "whole"), progress=False)
    assert (out / "checkpoint.prev.npz").exists()
    ckpt = out / "checkpoint.npz"
    ckpt.write_bytes(ckpt.read_bytes()[:1000])  # truncated
    (out / ".ckpt-left-by-a-kill.npz").write_bytes(b"partial")
    notes = []
    resumed = job.run_job(spec, str(out), resume=True, progress=False, notes=notes)
    assert any("previous checkpoint" in n for n in notes)
    assert any("temporary" in n for n in notes)
    assert not (out / ".ckpt-left-by-a-kill.npz").exists()
    for a, b in zip(jax_leaves(whole.state), jax_leaves(resumed.state), strict=True):
        np.testing.assert_array_equal(a, b)
    with h5py.File(tmp_path / "whole" / "run.h5") as f, h5py.File(out / "run.h5") as g:
        np.testing.assert_array_equal(f["observables/kinetic_energy/value"][()],
                                      g["observables/kinetic_energy/value"][()])
    damaged = tmp_path / "damaged.npz"
    damaged.write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(checkpoint.DamagedCheckpointError, match="damaged.npz is damaged"):
        checkpoint.load(str(damaged), spec.scene(spec.build()[1]))


def jax_leaves(state):
    import jax

    return [np.asarray(x) for x in jax.tree_util.tree_leaves(state)]


# ----------------------------------------------------------------------------- failures


def test_a_failing_run_writes_its_last_good_state_and_says_one_line(tmp_path, monkeypatch,
                                                                   capsys):
    monkeypatch.setattr(wj.stability, "check_time_step", lambda *a, **k: None)
    text = TINY.replace("dt = 1e-3", "dt = 0.1").replace("every = 100", "every = 1").replace(
        "xyz_every = 200", "xyz_every = 2").replace("checkpoint_every = 200",
                                                    "checkpoint_every = 2")
    text = text.replace("duration = 0.4", "duration = 2.0").replace("duration = 0.8",
                                                                    "duration = 40.0")
    path = tmp_path / "unstable.toml"
    path.write_text(text)
    out = tmp_path / "run"
    code = cli.main(["run", str(path), "--out", str(out), "--quiet", "--cores", "all"])
    err = capsys.readouterr().err.strip()
    assert code == 3, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "unstable" in err and "last_good_state.npz" in err
    spec = scenefile.loads(text)
    last = checkpoint.load(str(out / "last_good_state.npz"), spec.scene(spec.build()[1]))
    assert np.all(np.isfinite(np.asarray(last.derivatives)))
    with h5py.File(out / "run.h5") as f:
        steps = f["observables/kinetic_energy/step"][()]
        frames = f["particles/all/position/step"][()]
    # only real records: strictly increasing, none beyond the last good step
    assert np.all(np.diff(steps) > 0) and steps.max() <= int(last.step)
    assert frames[-1] == int(last.step)


def test_failed_records_are_only_the_real_ones(gas):
    particles, box = gas
    particles = wj.configurations.thermal_velocities(particles, 1.0, seed=6)
    scene = wj.Scene(box, repulsion="hertz")
    params = wj.Params(dt=0.5)
    s = wj.initial_state(scene, particles, params, check_dt=False)
    with pytest.raises(wj.UnstableRunError) as err:
        wj.run(scene, s, params, 200, wj.Record(("kinetic_energy",), every=1))
    steps = err.value.records["step"]
    assert len(steps) == err.value.step  # one record per good step, no frozen copies
    np.testing.assert_array_equal(steps, np.arange(1, err.value.step + 1))


# ----------------------------------------------------------------------------- silent results


def test_sweeping_dt_or_a_field_every_stage_sets_is_refused():
    with pytest.raises(scenefile.SceneFileError, match="^sweep.dt: dt cannot be swept"):
        tiny(TINY + "\n[sweep]\ndt = [5e-4, 2.5e-4]\n")
    # TINY's first stage sets drag and tilt, and overrides accumulate: a sweep of either would
    # change nothing
    with pytest.raises(scenefile.SceneFileError, match="^sweep.drag: the first stage"):
        tiny(TINY + "\n[sweep]\ndrag = [0.1, 0.2]\n")
    with pytest.raises(scenefile.SceneFileError, match="^sweep.tilt_deg: the first stage"):
        tiny(TINY + "\n[sweep]\ntilt_deg = [10.0, 20.0]\n")
    # a field that only a later stage sets is swept until then
    later = TINY.replace("{ tilt = 0.0, drag = 0.5 }", "{ tilt = 0.0 }")
    spec = tiny(later + "\n[sweep]\ndrag = [0.1, 0.2]\n")
    stages = job.stage_parameters(spec, spec.sweep_points())
    assert list(stages[0].drag) == [0.1, 0.2] and float(stages[1].drag) == 0.0
    # the built-in example sets the tilt in both of its stages
    assert cli.main(["sweep", "wet_pile", "tilt_deg=10,60", "--quiet", "--out", "unused"]) == 2


def test_a_stage_of_a_fraction_of_a_record_interval_is_refused():
    with pytest.raises(scenefile.SceneFileError,
                       match=r"^stages\[1\].duration: 0.85 is not a whole number.*0.8 or 0.9"):
        job.plan(tiny(TINY.replace("duration = 0.8", "duration = 0.85")))
    with pytest.raises(scenefile.SceneFileError, match=r"^stages\[0\].duration"):
        job.plan(tiny(TINY.replace("duration = 0.4", "duration = 1e-9")))
    chunk, steps = job.plan(tiny())
    assert steps == [400, 800]


@pytest.mark.parametrize("field,value", [("dt", "0.0004"), ("gravity", True), ("dt", "abc"),
                                         ("tilt", None)])
def test_parameters_of_the_wrong_type_name_the_field(field, value):
    with pytest.raises(InvalidInputError, match=f"parameter {field} must be a real number"):
        wj.model.parameters.validate_params(wj.Params(**{field: value}))


def test_scene_flags_must_be_booleans():
    with pytest.raises(InvalidInputError, match="Scene.drag must be True or False"):
        wj.Scene(wj.PeriodicBox(6.0), drag="no")
    with pytest.raises(InvalidInputError, match="Scene.damping"):
        wj.Scene(wj.PeriodicBox(6.0), damping=1)


def test_overlapping_mobile_disks_are_refused_and_named():
    scene = wj.Scene(wj.PeriodicBox(6.0), repulsion="hertz")
    params = wj.Params(dt=1e-3)
    stuck = wj.make_particles([[1.0, 1.0], [1.0, 1.0], [3.0, 3.0]], 0.5)
    with pytest.raises(InvalidInputError, match="disks 0 and 1 start overlapping by 2"):
        wj.initial_state(scene, stuck, params)
    deep = wj.make_particles([[1.0, 1.0], [1.2, 1.0], [3.0, 3.0]], 0.5)  # 80 % of a diameter
    with pytest.raises(InvalidInputError, match="disks 0 and 1 start overlapping by 1.6"):
        wj.initial_state(scene, deep, params, check_dt=False)
    # a soft start is allowed when asked for, and touching disks are fine
    wj.initial_state(scene, deep, params, check_dt=False, max_overlap=None)
    touching = wj.make_particles([[1.0, 1.0], [2.0, 1.0], [3.0, 3.0]], 0.5)
    wj.initial_state(scene, touching, params)


# ----------------------------------------------------------------------------- crashes


def test_a_dilute_gas_without_any_pair_runs():
    particles, box = wj.configurations.random_box(10, 0.01, seed=0)
    scene = wj.Scene(box, repulsion="hertz")
    state = wj.initial_state(scene, particles, wj.Params(dt=1e-3))
    res = wj.run(scene, state, wj.Params(dt=1e-3), 50)
    assert int(res.state.step) == 50


def test_a_scene_without_mobile_disks_is_refused_in_words(tmp_path):
    with pytest.raises(InvalidInputError, match="no disk is mobile"):
        job.run_job(tiny(TINY.replace("layers = 1", "layers = 0")), str(tmp_path / "o"),
                    progress=False)


def test_cli_errors_are_one_line_with_an_exit_code(tmp_path, capsys):
    assert cli.main(["render", str(tmp_path / "nosuchdir")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a run folder" in err
    job.run_job(tiny(), str(tmp_path / "run"), progress=False)
    assert cli.main(["render", str(tmp_path / "run"), "--profiles"]) == 2
    assert "no profiles recorded" in capsys.readouterr().err
    with pytest.raises(InvalidInputError):
        cli.main(["render", str(tmp_path / "nosuchdir"), "--debug"])
    # the dt guard names the stage
    path = tmp_path / "fast.toml"
    path.write_text(TINY.replace("dt = 1e-3", "dt = 0.05"))
    assert cli.main(["run", str(path), "--out", str(tmp_path / "fast"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wetjax: error: stages[0] (settle):") and "Use dt <=" in err
    assert not (tmp_path / "fast").exists()


def test_profiles_of_a_sweep_are_the_chosen_replicas(tmp_path, monkeypatch):
    text = TINY.replace('"kinetic_energy"]', '"kinetic_energy", "profile_velocity"]')
    spec = tiny(text + "\n[sweep]\ngravity = [0.5, 6.0]\n")
    out = tmp_path / "sweep"
    res = job.run_job(spec, str(out), progress=False)
    seen = {}

    def spy(path, records, **kw):
        seen.update(records=records, title=kw.get("title"))
        return path

    monkeypatch.setattr(wj.render, "profiles", spy)
    assert cli.main(["render", str(out), "--profiles", "--replica", "1"]) == 0
    np.testing.assert_allclose(seen["records"]["profile_velocity"],
                               res.records["profile_velocity"][1], rtol=1e-12)
    assert "replica 1" in seen["title"] and "gravity" in seen["title"]
    assert cli.main(["render", str(out), "--profiles", "--replica", "5"]) == 2
    assert os.path.exists(out / "snapshot.png")


# ----------------------------------------------------------------------------- the CLI as a tool


class _Terminal:
    def __init__(self):
        self.text = ""

    def write(self, s):
        self.text += s

    def flush(self):
        pass

    def isatty(self):
        return True


def test_progress_says_compiling_clears_its_line_and_rates_after_the_first_chunk(monkeypatch):
    clock = iter([30.0, 31.0, 32.0])  # the first chunk ended at 30 s (it compiled)
    monkeypatch.setattr("wetjax.sim.progress._time.perf_counter", lambda: next(clock))
    term = _Terminal()
    bar = wj.sim.runner.Progress(True, 3000, 100, stream=term)
    bar.begin()
    assert "compiling" in term.text
    bar.update(1000, 0.1)   # the chunk that compiled
    assert "compiled" in term.text.split(bar.CLEAR)[-1]
    bar.update(1000, 0.2)   # 1000 steps of 100 disks in 1 s
    last = term.text.split(bar.CLEAR)[-1]
    assert "1e+05 disk-steps/s" in last and "1 s left" in last
    bar.note("neighbour list grown", recompiles=False)
    bar.update(1000, 0.3)
    assert "neighbour list grown" in term.text.split(bar.CLEAR)[-1]
    assert term.text.endswith("\n") and term.text.count(bar.CLEAR) == 5


def test_a_job_keeps_a_log(tmp_path):
    out = tmp_path / "logged"
    job.run_job(tiny(), str(out), progress=False)
    lines = (out / "log.txt").read_text().splitlines()
    assert lines[1].split()[1:] == ["step", "time", "stage", "wall_s", "disk_steps_per_s",
                                    "bridges", "kinetic_energy"]
    rows = [line.split() for line in lines[2:]]
    assert [int(r[0]) for r in rows] == [200, 400, 600, 800, 1000, 1200]
    assert [r[2] for r in rows] == ["settle", "settle", "tilt", "tilt", "tilt", "tilt"]


def test_validate_checks_without_running(tmp_path, capsys):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    assert cli.main(["validate", str(path)]) == 0
    out = capsys.readouterr().out
    assert "tiny: valid" in out and "stage tilt: 800 steps" in out
    assert not (tmp_path / "runs").exists()
    path.write_text(TINY.replace("dt = 1e-3", "dt = 0.05"))
    assert cli.main(["validate", str(path)]) == 2
    assert "stages[0] (settle)" in capsys.readouterr().err


def test_a_local_file_wins_over_a_built_in_example(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "wet_pile.toml").write_text(TINY.replace('name = "tiny"', 'name = "mine"'))
    assert cli.main(["validate", "wet_pile"]) == 0
    captured = capsys.readouterr()
    assert "mine: valid" in captured.out and "local file wet_pile.toml" in captured.err


def test_a_finished_run_can_be_extended(tmp_path):
    out = tmp_path / "run"
    job.run_job(tiny(), str(out), progress=False)
    longer = tiny(TINY.replace("duration = 0.8", "duration = 1.2"))
    whole = job.run_job(longer, str(tmp_path / "whole"), progress=False)
    with pytest.raises(InvalidInputError, match="--extend"):
        job.run_job(longer, str(out), resume=True, progress=False)
    other = tiny(TINY.replace("duration = 0.8", "duration = 1.2").replace("gravity = 1.5",
                                                                          "gravity = 1.4"))
    with pytest.raises(InvalidInputError, match="more than a longer last stage"):
        job.run_job(other, str(out), resume=True, extend=True, progress=False)
    notes = []
    extended = job.run_job(longer, str(out), resume=True, extend=True, progress=False,
                           notes=notes)
    assert any("extending stage 'tilt'" in n for n in notes)
    for a, b in zip(jax_leaves(whole.state), jax_leaves(extended.state), strict=True):
        np.testing.assert_array_equal(a, b)
    with h5py.File(tmp_path / "whole" / "run.h5") as f, h5py.File(out / "run.h5") as g:
        np.testing.assert_array_equal(f["observables/kinetic_energy/value"][()],
                                      g["observables/kinetic_energy/value"][()])
    assert "duration = 1.2" in (out / "scene.toml").read_text()


def test_a_scene_can_start_from_an_xyz_frame_and_its_overlaps_are_checked(tmp_path):
    first = job.run_job(tiny(), str(tmp_path / "first"), progress=False)
    xyz = tmp_path / "first" / "snapshots.xyz"
    text = TINY.replace('builder = "regular_pile"\nlayers = 1\nper_layer = 4',
                        f'builder = "from_xyz"\npath = "{xyz}"')
    spec = tiny(text)
    particles, boundary = spec.build()
    np.testing.assert_allclose(particles.position, np.asarray(first.state.position), rtol=1e-11)
    np.testing.assert_allclose(particles.velocity, np.asarray(first.state.velocity), rtol=1e-11)
    assert boundary.width == 4.0 * 1.125 or boundary.width > 0
    job.run_job(spec, str(tmp_path / "second"), progress=False)
    # a frame whose disks were pushed onto each other is refused, naming them
    lines = xyz.read_text().splitlines()
    n = int(lines[0])
    last = lines[-n:]
    a, b = last[-1].split(), last[-2].split()
    a[1], a[2] = b[1], b[2]
    lines[-1] = " ".join(a)
    xyz.write_text("\n".join(lines) + "\n")
    with pytest.raises(InvalidInputError, match=f"disks {n - 2} and {n - 1} start overlapping"):
        job.run_job(tiny(text), str(tmp_path / "third"), progress=False)


def test_help_version_examples_and_scene_file_errors_do_not_load_the_engine(tmp_path):
    """Structural, not timed (speed is measured, not asserted): --help, --version and examples
    import no JAX at all; a bad scene file is reported without importing jax-md (which is
    what makes the engine slow to load)."""
    import subprocess
    import sys

    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.replace("gravity = 1.5", "gravity = -1.5"))
    script = (
        "import sys, contextlib, io\n"
        "from wetjax import cli\n"
        "for argv in (['--help'], ['--version']):\n"
        "    with contextlib.redirect_stdout(io.StringIO()):\n"
        "        try:\n"
        "            cli.main(argv)\n"
        "        except SystemExit:\n"
        "            pass\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    assert cli.main(['examples']) == 0\n"
        "assert 'jax' not in sys.modules, 'help/version/examples imported jax'\n"
        f"assert cli.main(['run', {str(bad)!r}, '--out', {str(tmp_path / 'o')!r}]) == 2\n"
        "assert 'jax_md.partition' not in sys.modules, 'a scene-file error imported jax-md'\n"
        "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
    assert "parameters.gravity" in out.stderr


def test_pictures_have_units_periodic_images_and_scaled_arrows():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    box = wj.PeriodicBox(6.0)
    particles = wj.make_particles([[0.1, 3.0], [3.0, 5.95], [3.0, 3.0]], 0.5,
                                  velocity=[[0.0, 0.0], [0.0, 0.0], [4.0, 0.0]])
    fig, ax = plt.subplots()
    wj.render.draw_frame(ax, box, particles.position, particles.radius, particles.mobile,
                         np.zeros(3), velocity=particles.velocity, title="t = 0")
    # disk 0 crosses x = 0, disk 1 crosses y = 6: each is drawn twice, disk 2 once
    assert len(ax.collections[0].get_paths()) == 5
    assert ax.get_xlabel() == "x [d]" and ax.get_ylabel() == "y [d]"
    quiver = ax.collections[1]
    assert quiver.scale == pytest.approx(4.0)  # the fastest arrow is one diameter long
    assert "speed 4" in ax.get_title()
    plt.close(fig)


def test_a_flow_that_outgrows_its_time_step_stops_with_the_speed_named():
    """Two disks flying apart at relative speed 200 with dt = 2e-3 open 0.4 per step, more than
    half the skin (0.3): the run stops after the chunk in which that is seen, with the speed and
    a time step that would do."""
    particles = wj.make_particles([[3.0, 3.0], [6.0, 3.0], [9.0, 9.0]], 0.5,
                                  velocity=[[-100.0, 0.0], [100.0, 0.0], [0.0, 0.0]])
    scene = wj.Scene(wj.PeriodicBox(12.0), repulsion="hertz")
    params = wj.Params(dt=2e-3)
    state = wj.initial_state(scene, particles, params, check_dt=False)
    with pytest.raises(wj.FlowTooFastError) as err:
        wj.run(scene, state, params, 20, chunk_steps=10)
    e = err.value
    assert e.speed == pytest.approx(200.0, rel=1e-9)  # 2 max |v - v_cm|, v_cm = 0
    assert e.safe_dt * e.speed == pytest.approx(0.15)
    assert "relative to each other" in str(e) and "dt <= " in str(e)
    assert isinstance(e, wj.UnstableRunError) and int(e.last_good_state.step) == 10
    # at a time step the message recommends, the same run goes on
    slow = params.replace(dt=e.safe_dt * 0.99)
    wj.run(scene, wj.initial_state(scene, particles, slow, check_dt=False), slow, 20,
           chunk_steps=10)


def test_a_closed_pipe_is_not_an_error():
    """`wetjax examples | head -1`: the reader goes away before the listing is written; the
    command ends quietly with 0 instead of printing "error: Broken pipe"."""
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "wetjax", "examples"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    p.stdout.close()  # the reader is gone before anything is written
    err = p.stderr.read()
    assert p.wait(timeout=60) == 0 and "error" not in err, err
