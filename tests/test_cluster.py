"""Beyond one process: an SPMD batch over two jax.distributed processes, and replica sweeps as
tasks of a local Dask cluster that survive a killed worker."""

import json
import os
import signal
import sys
import textwrap
import threading
import time

import jax
import numpy as np
import pytest
from conftest import fusion_emitters, run_bound

import wetjax as wj
from wetjax.parallel import distributed

SPMD_SCRIPT = textwrap.dedent(r"""
    import sys
    import wetjax as wj
    from wetjax.parallel import distributed
    distributed.initialize()          # from WETJAX_COORDINATOR / _NUM_PROCESSES / _PROCESS_ID
    import jax, numpy as np
    wj.enable_float64()
    assert jax.process_count() == 2 and len(jax.devices()) == 2, jax.devices()
    assert len(jax.local_devices()) == 1
    particles, box = wj.configurations.random_box(24, 0.45, seed=3)
    particles = wj.configurations.thermal_velocities(particles, 0.5, seed=1)
    scene = wj.Scene(box, bridges="minimal", drag=True)
    params = wj.Params(dt=5e-4, drag=np.array([0.0, 0.1, 0.2, 0.3]), rupture_separation=0.05)
    state = wj.sharding.shard_batch(wj.initial_states(scene, particles, params))
    # each process holds two of the four replicas
    assert len(state.derivatives.addressable_shards) == 1
    assert state.derivatives.addressable_shards[0].data.shape[0] == 2
    res = wj.run(scene, state, params, 1000, wj.Record(("kinetic_energy", "bridges"), every=250))
    final = wj.sharding.tree_to_host(res.state)
    np.savez(sys.argv[1] + f"-{jax.process_index()}.npz", kinetic_energy=res["kinetic_energy"],
             bridge_count=res["bridges"], position=final.position, bridges=final.bridges)
    print("OK", jax.process_index())
""")


@fusion_emitters
def test_two_processes_one_spmd_program_match_one_process(tmp_path):
    """Four replicas split over two jax.distributed processes (one CPU device each, gloo
    collectives, coordinator on the loopback address) give what one process gives, bit for
    bit, in both processes (each sees the whole batch's records)."""
    script = tmp_path / "spmd.py"
    script.write_text(SPMD_SCRIPT)
    env = dict(os.environ)  # conftest's compilation cache, inherited
    # conftest's compile settings, without any host device count (one device a process)
    env["XLA_FLAGS"] = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split()
                                if "device_count" not in f)
    done = distributed.launch_local([str(script), str(tmp_path / "out")], 2, timeout_s=600,
                                    env=env)
    for proc in done:
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "OK" in proc.stdout
    particles, box = wj.configurations.random_box(24, 0.45, seed=3)
    particles = wj.configurations.thermal_velocities(particles, 0.5, seed=1)
    scene = wj.Scene(box, bridges="minimal", drag=True)
    params = wj.Params(dt=5e-4, drag=np.array([0.0, 0.1, 0.2, 0.3]), rupture_separation=0.05)
    alone = wj.run(scene, wj.initial_states(scene, particles, params), params, 1000,
                   wj.Record(("kinetic_energy", "bridges"), every=250))
    for k in range(2):
        got = np.load(tmp_path / f"out-{k}.npz")
        np.testing.assert_array_equal(got["kinetic_energy"], alone["kinetic_energy"])
        np.testing.assert_array_equal(got["bridge_count"], alone["bridges"])
        np.testing.assert_array_equal(got["position"], np.asarray(alone.state.position))
        np.testing.assert_array_equal(got["bridges"], np.asarray(alone.state.bridges))
    assert alone["bridges"][:, -1].sum() > 0  # the batch really was wet


def test_initialize_refuses_bad_arguments_and_a_started_runtime():
    with pytest.raises(wj.InvalidInputError, match="together"):
        distributed.initialize("127.0.0.1:1234")
    with pytest.raises(wj.InvalidInputError, match="host:port"):
        distributed.initialize("localhost", 2, 0)
    with pytest.raises(wj.InvalidInputError, match="process_id"):
        distributed.initialize("127.0.0.1:1234", 2, 2)
    jax.numpy.zeros(1).block_until_ready()  # this test process has computed already
    with pytest.raises(wj.InvalidInputError, match="first thing"):
        distributed.initialize("127.0.0.1:1234", 2, 0)


def test_cluster_without_dask_says_what_to_install(monkeypatch):
    from wetjax.parallel import cluster

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(wj.InvalidInputError, match=r"\.\[cluster\]"):
        cluster.client_for("tcp://127.0.0.1:1")


def _replica_scene():
    particles, box = wj.configurations.random_box(30, 0.5, seed=3)
    particles = wj.configurations.thermal_velocities(particles, 0.5, seed=1)
    scene = wj.Scene(box, drag=True)
    return scene, particles, wj.Params(dt=5e-4, drag=np.array([0.0, 0.3]))


@run_bound  # runs more than it compiles (4 x 240,000 steps: 105 s at -O0, 83 s at -O3)
def test_cluster_sweep_survives_a_killed_worker(tmp_path):
    """Two replicas as tasks of a local Dask cluster of two worker processes; once a replica has
    checkpointed, its worker is killed (SIGKILL). Dask reruns the task elsewhere, it resumes
    from the replica's checkpoint, and both replicas end bit-identical to runs of their own."""
    from distributed import Client, LocalCluster

    scene, particles, params = _replica_scene()
    # 30 chunks: the first half (14 checkpoints before step 30,000) is the window for the kill,
    # many times the poll's 10 ms
    steps, chunk = 60_000, 2_000
    record = wj.Record(("kinetic_energy",), every=1_000)
    folder = tmp_path / "ckpt"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as local, Client(local) as client:
        pids = client.run(os.getpid)
        out, errors = {}, []

        def sweep():
            try:
                out["results"] = wj.run_replicas(scene, particles, params, steps, record=record,
                                                 chunk_steps=chunk, checkpoint_dir=str(folder),
                                                 cluster=client)
            except BaseException as err:  # noqa: BLE001 -- re-raised in the test's thread
                errors.append(err)

        thread = threading.Thread(target=sweep)
        thread.start()
        killed, deadline = None, time.time() + 400
        while killed is None and thread.is_alive() and time.time() < deadline:
            for k in range(2):
                path = folder / f"replica-{k}.npz"
                if not path.exists():
                    continue
                step = wj.checkpoint.saved_step(str(path))
                if not 0 < step < steps // 2:
                    continue
                for worker, keys in client.processing().items():
                    if any(str(key).startswith(f"wetjax-replica-{k}-") for key in keys):
                        os.kill(pids[worker], signal.SIGKILL)
                        killed = (k, step)
                        break
                if killed:
                    break
            time.sleep(0.01)
        thread.join(timeout=600)
    assert not errors, errors
    assert killed is not None, "no worker was caught mid-replica"
    results = out["results"]
    k, step = killed
    assert results.resumed_from[k] >= step > 0  # the rerun started from the checkpoint
    for i, res in enumerate(results):
        p = params.replace(drag=float(params.drag[i]))
        alone = wj.run(scene, wj.initial_state(scene, particles, p), p, steps, record,
                       chunk_steps=chunk)
        for x, y in zip(jax.tree_util.tree_leaves(res.state),
                        jax.tree_util.tree_leaves(alone.state), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        np.testing.assert_array_equal(res["kinetic_energy"], alone["kinetic_energy"])
        assert len(res["kinetic_energy"]) == steps // record.every


@pytest.mark.long
def test_scene_file_sweep_on_a_local_cluster_matches_single_runs(tmp_path):
    """`wetjax sweep --cluster`: every point is the job `wetjax run` runs for that point alone,
    in OUT/replica-<k>/, whichever worker ran it; a resumed sweep keeps finished points as they
    are; a second sweep into the folder is refused."""
    from wetjax.cli import examples
    from wetjax.io import outputs
    from wetjax.jobs import job, scenefile
    from wetjax.parallel import cluster

    spec = scenefile.load(examples()["tilt_sweep"])
    data = spec.to_dict()
    data["sweep"] = {"tilt_deg": [50.0, 90.0], "gravity": [3.0]}
    data["stages"][0]["duration"] = 1.0
    spec = scenefile.from_dict(data)
    out = tmp_path / "sweep"
    with cluster.local_cluster(2) as local:
        done = cluster.run_sweep(spec, str(out), local.scheduler_address)
        assert [d["resumed"] for d in done] == [False, False]
        again = cluster.run_sweep(spec, str(out), local.scheduler_address, resume=True)
        assert [d["resumed"] for d in again] == [True, True]
        with pytest.raises(wj.InvalidInputError, match="not empty"):
            cluster.run_sweep(spec, str(out), local.scheduler_address)
    index = json.loads((out / "sweep.json").read_text())
    assert [p["values"]["tilt_deg"] for p in index["points"]] == [50.0, 90.0]
    for k, point in enumerate(spec.sweep_points()):
        job.run_job(cluster.point_spec(spec, point), str(tmp_path / f"alone-{k}"),
                    progress=False)
        frames, records = outputs.read_h5md(str(out / f"replica-{k}" / "run.h5"))
        ref_frames, ref_records = outputs.read_h5md(str(tmp_path / f"alone-{k}" / "run.h5"))
        assert records.keys() == ref_records.keys() and len(frames) == len(ref_frames) > 0
        for name in records:
            np.testing.assert_array_equal(records[name], ref_records[name])
        np.testing.assert_array_equal(frames[-1]["position"], ref_frames[-1]["position"])
    # the points really got their own tilts: at g = 3 the 90 deg pile yields (g_c = 1.43), the
    # 50 deg one holds (g_c = 4.36)
    shift = []
    for k in range(2):
        com = outputs.read_h5md(str(out / f"replica-{k}" / "run.h5"))[1]["center_of_mass"]
        shift.append(abs(float(com[-1, 0] - com[0, 0])))
    assert shift[1] > 10 * shift[0]


def test_cli_cluster_errors_are_one_line_before_any_work(tmp_path, monkeypatch, capsys):
    from wetjax.cli import main

    out = str(tmp_path / "run")
    assert main(["sweep", "tilt_sweep", "gravity=1,3", "--cluster", "local", "--extend",
                 "--out", out]) == 2
    assert "--extend is not available with --cluster" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "distributed", None)
    assert main(["sweep", "tilt_sweep", "gravity=1,3", "--cluster", "tcp://127.0.0.1:1",
                 "--out", out]) == 2
    assert '.[cluster]' in capsys.readouterr().err
    assert not os.path.exists(out)
