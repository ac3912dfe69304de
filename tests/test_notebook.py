"""experiments/explore.ipynb runs top to bottom (small sizes), so it never rots."""

import os

import nbformat
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_explore_notebook_executes(tmp_path):
    nb = nbformat.read(os.path.join(ROOT, "experiments", "explore.ipynb"), as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))
    assert "g_c =" in text and "yielded=True" in text and "yielded=False" in text
    assert (tmp_path / "explore.gif").exists()
