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
