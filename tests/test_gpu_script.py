"""benchmarks/gpu.py, the prepared GPU measurement, runs its code paths on the CPU (--cpu
--tiny): every kind of row (single systems dry and wet in each precision, vmapped ensembles,
the gradient) comes out of the one command, so the script works on the day a GPU is lent."""

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.long
def test_gpu_script_runs_on_the_cpu_in_its_tiny_setting(tmp_path):
    out = tmp_path / "gpu.json"
    done = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "gpu.py"), "--cpu",
                           "--tiny", "--out", str(out)], capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["platform"] == "cpu" and result["setting"] == "tiny" and not result["skipped"]
    rows = result["rows"]
    assert not [r for r in rows if "error" in r], rows
    kinds = {(r["kind"], r.get("scene"), r.get("dtype")) for r in rows}
    assert {("single", "dry", "float64"), ("single", "wet", "float32"),
            ("single", "dry", "mixed"), ("ensemble", "wet", "float64"),
            ("gradient", None, None)} <= kinds
    assert all(r["disk_steps_per_s"] > 0 for r in rows if r["kind"] != "gradient")
    assert [r for r in rows if r["kind"] == "gradient"][0]["time_ratio"] > 0
