"""Reliability details of issue 39: file permissions, the NaN in an input file, validate's
overlap check, the core a CLI job chooses, Ctrl-C."""

import os
import stat

import numpy as np
import pytest

import wetjax as wj
from wetjax import checkpoint
from wetjax.io import outputs


def _gas():
    particles, box = wj.configurations.random_box(12, 0.3, seed=1)
    scene = wj.Scene(box, repulsion="hertz")
    return particles, box, scene, wj.Params(dt=1e-3)


def test_checkpoints_are_written_with_the_outputs_permissions(tmp_path):
    particles, _, scene, params = _gas()
    path = tmp_path / "c.npz"
    old = os.umask(0o022)
    try:
        checkpoint.save(str(path), wj.initial_state(scene, particles, params))
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_a_nan_in_an_xyz_file_names_the_file_and_the_disk(tmp_path):
    particles, box, scene, params = _gas()
    path = tmp_path / "in.xyz"
    outputs.write_xyz(str(path), box, wj.initial_state(scene, particles, params))
    lines = path.read_text().splitlines()
    row = lines[2 + 3].split()
    row[1] = "nan"
    lines[2 + 3] = " ".join(row)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(wj.InvalidInputError, match=r"in\.xyz, frame -1: disk 3 .* position"):
        outputs.configuration_from_xyz(str(path))
    assert np.isfinite(outputs.read_xyz(str(path))[0]["radius"]).all()


def _xyz_scene(tmp_path, extra=""):
    """A from_xyz scene file whose disks 0 and 1 sit 0.05 apart (radius 0.5 each)."""
    particles, box, scene, params = _gas()
    pos = np.array(particles.position)
    pos[1] = pos[0] + [0.05, 0.0]
    path = tmp_path / "close.xyz"
    outputs.write_xyz(str(path), box, wj.initial_state(
        scene, particles._replace(position=pos), params, max_overlap=None))
    toml = tmp_path / "close.toml"
    toml.write_text(f"""
[scene]
name = "close"

[geometry]
builder = "from_xyz"
path = "{path}"
{extra}

[forces]
repulsion = "hertz"

[parameters]
dt = 1e-4

[[stages]]
name = "run"
duration = 0.01
""")
    return toml


def test_validate_refuses_overlapping_disks_as_run_does(tmp_path):
    """``validate`` makes every start check a run makes: two disks 0.05 apart are refused by
    both with the same message, which names the scene file's key for the allowance."""
    from wetjax.jobs import job, scenefile

    spec = scenefile.load(str(_xyz_scene(tmp_path)))
    with pytest.raises(wj.InvalidInputError, match=r"disks 0 and 1 start overlapping.*"
                       r"\[geometry\] max_overlap"):
        job.validate(spec)
    with pytest.raises(wj.InvalidInputError, match="disks 0 and 1 start overlapping"):
        job.run_job(spec, str(tmp_path / "out"), progress=False)
    allowed = scenefile.load(str(_xyz_scene(tmp_path, 'max_overlap = "any"')))
    assert "valid" in job.validate(allowed)[0]
    assert scenefile.loads(scenefile.dumps(allowed)) == allowed
    with pytest.raises(scenefile.SceneFileError, match="geometry.max_overlap"):
        scenefile.load(str(_xyz_scene(tmp_path, "max_overlap = -1")))


def test_ctrl_c_prints_one_line_keeps_the_checkpoint_and_exits_130(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from test_tool import TINY

    scene_path = tmp_path / "tiny.toml"
    scene_path.write_text(TINY.replace("duration = 0.8", "duration = 60000.0"))
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "wetjax", "run", str(scene_path), "--out",
                             str(out), "--quiet"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    ckpt = out / "checkpoint.npz"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if ckpt.exists() and checkpoint.metadata(str(ckpt))["global_step"] >= 1000:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    pressed_at = checkpoint.metadata(str(ckpt))["global_step"]
    # one press is enough: the handler sets a flag read after each chunk (an interrupt raised
    # inside a garbage-collector callback used to be swallowed: "Exception ignored in ...")
    proc.send_signal(signal.SIGINT)
    try:
        stdout, stderr = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError("the job ignored one Ctrl-C") from None
    assert proc.returncode == 130, (proc.returncode, stderr)
    lines = [line for line in stderr.splitlines() if line.strip().startswith("wetjax:")]
    assert len(lines) == 1 and "Traceback" not in stderr and "Exception ignored" not in stderr, \
        stderr
    assert "interrupted; the last checkpoint at step" in lines[0] and "--resume" in lines[0]
    # the stop wrote a checkpoint where it stopped, after the press
    stopped_at = checkpoint.metadata(str(ckpt))["global_step"]
    assert stopped_at > pressed_at and f"at step {stopped_at}" in lines[0]


def test_ctrl_c_before_the_first_checkpoint_says_force_starts_over(tmp_path):
    import argparse

    from wetjax import cli

    (tmp_path / "run").mkdir()
    args = argparse.Namespace(command="run", scene="x.toml", out_dir=str(tmp_path / "run"))
    assert "--force to start over" in cli._interrupted(args)


def test_two_processes_choosing_one_core_take_different_cores(tmp_path):
    """``--cores one`` (``cores.parse("one")``) takes a core no other wetjax process holds (a
    lock per core, held for the process's life)."""
    import subprocess
    import sys

    from wetjax.parallel import cores

    if len(cores.available_cores()) < 2:
        pytest.skip("needs two cores")
    code = ("import sys, time; from wetjax.parallel import cores; "
            "print(cores.parse('one')[0], cores.CHOSEN['how'], flush=True); "
            "sys.stdin.read()")
    # a lock folder of their own: this test process's other tests may hold the shared one's
    env = dict(os.environ, WETJAX_CORE_LOCKS=str(tmp_path))
    procs = [subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    chosen = [p.stdout.readline().split()[0] for p in procs]
    for p in procs:
        p.communicate("")
    assert len(set(chosen)) == 2, chosen


def test_progress_restarts_its_rate_after_a_recompilation():
    import io

    from wetjax.sim.runner import Progress

    out = io.StringIO()
    bar = Progress(True, 1000, 10, stream=out, force=True)
    bar.begin(100)
    assert "first chunk (100 of 1000 steps" in out.getvalue()
    bar.update(100, 0.1)
    bar.update(100, 0.2)
    assert "disk-steps/s" in out.getvalue().rsplit(Progress.CLEAR, 1)[-1]
    bar.note("neighbour list grown to 9 slots per disk: recompiling")
    bar.update(100, 0.3)
    assert "compiled; rate from the next chunk on" in out.getvalue().rsplit(Progress.CLEAR, 1)[-1]


def test_help_is_plain_and_names_only_each_commands_options(capsys):
    from wetjax import cli

    for argv in (["--help"], ["run", "--help"], ["sweep", "--help"]):
        with pytest.raises(SystemExit):
            cli.main(argv)
    text = capsys.readouterr().out
    top, run, sweep = text.split("usage: ")[1:]
    assert "``" not in top and ":mod:" not in top
    assert "--cluster" not in run and "--cluster" in sweep
    assert "checkpoint" in run  # a description, not just the usage line


def test_snapshots_from_files_draw_bridges_the_top_wall_and_a_legend():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from wetjax.io import render

    box = wj.Channel(6.0, top_wall=4.0, wall="specular")
    pos = np.array([[1.0, 1.0], [2.005, 1.0], [4.0, 1.0], [4.0, 0.0]])
    fig, ax = plt.subplots()
    render.draw_frame(ax, box, pos, np.full(4, 0.5), np.array([True, True, True, False]),
                      np.array([1, 1, 0, 0]), rupture_separation=0.01)
    segments = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(segments) == 1 and len(segments[0].get_segments()) == 1
    assert any(abs(line.get_ydata()[0] - 4.0) < 1e-12 for line in ax.lines)  # the top wall
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["mobile, bridged", "mobile, no bridge", "immobile"]
    plt.close(fig)


def test_profile_pictures_split_the_stress_and_label_units():
    """The averaged-profile figure draws the stress as a kinetic and a static panel of three
    components (xx, xy, yy; yx = xy), not eight series in one, and labels values with units."""
    from wetjax.io import render

    fake = {"profile_stress": {}, "profile_velocity": {}, "profile_temperature": {}}
    panels = render._panels(fake)
    titles = [title for _, title, _ in panels]
    assert titles == ["kinetic stress", "static stress", "velocity", "temperature"]
    assert [c for _, c in panels[1][2]] == [4, 5, 7]  # static xx, xy, yy of (part, a, b)
    assert render.value_label("profile_temperature") == "granular temperature T_G [f_LB d]"
    assert render.value_label("profile_stress").endswith("[f_LB / d]")
