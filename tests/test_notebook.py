"""The quickstart notebook runs headless from top to bottom (train smoke, sweep, plots, render)."""

import os

import pytest

pytestmark = pytest.mark.slow   # trains or compiles whole runs (see pyproject markers)

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOK = os.path.join(ROOT, "examples", "quickstart.ipynb")


def test_quickstart_notebook_runs():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": ROOT}})
    client.execute()                       # raises CellExecutionError on the first failing cell
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    assert "completion" in text and "0.90" in text          # the printed p(Aggressive) sweep table
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3                                 # robustness curve, outcome bars, rendered scene
