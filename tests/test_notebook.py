"""experiments/explore.ipynb runs top to bottom (small sizes), so it never rots."""

import os

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.long
def test_explore_notebook_executes(tmp_path):
    nb = nbformat.read(os.path.join(ROOT, "experiments", "explore.ipynb"), as_version=4)
    # the kernel inherits the suite's -O0 build: it compiles more than it runs (one core, at
    # the sizes below: 115 s against 150 s at users' -O3)
    # the critical-angle sweep of section 2b smaller than stored (2 seeds x 8 tilts instead of
    # 3 x 15): the same code, a third of its time; both piles still bracket their angle
    first = next(k for k, c in enumerate(nb.cells) if c.cell_type == "code")
    nb.cells.insert(first + 1, nbformat.v4.new_code_cell("SEEDS, TILT_STEP = 2, 4.0"))
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    text = "".join(o.get("text", "") for o in outputs)
    assert "g_c =" in text and "yielded=True" in text and "yielded=False" in text
    # the three uses: critical angles over seeds in one vmapped program, a threshold from a
    # gradient, a calibration that recovers the bridge force it was made with
    assert text.count("critical angle between") >= 2
    recovered = float(text.split("recovered f_LB = ")[1].split()[0])
    assert abs(recovered - 1.0) < 0.05 and "(converged)" in text
    assert (tmp_path / "explore.gif").exists()
    # the figures are shown inline (Jupyter's non-interactive inline backend), not swallowed
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 2


def test_explore_notebook_is_stored_with_its_outputs():
    nb = nbformat.read(os.path.join(ROOT, "experiments", "explore.ipynb"), as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.get("execution_count") for c in code)
    assert sum("image/png" in o.get("data", {}) for c in code for o in c.get("outputs", [])) >= 2
    text = "".join(o.get("text", "") for c in code for o in c.get("outputs", []))
    assert "recovered f_LB" in text and "critical angle between" in text
