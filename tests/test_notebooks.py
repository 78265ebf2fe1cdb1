"""Every notebook runs top to bottom in quick mode (PDJAX_QUICK=1: a reduced plate, few steps) and draws
its pictures."""

from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # minutes: the whole module runs the full plate or a calibration

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_the_documented_notebooks_are_there():
    """The three the README and docs name; the parametrised test below would pass on an empty folder."""
    assert {p.stem for p in NOTEBOOKS} >= {"calibrate", "explore", "paper_figures"}, [p.name for p in NOTEBOOKS]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_in_quick_mode(path, monkeypatch):
    monkeypatch.setenv("PDJAX_QUICK", "1")
    nb = nbformat.read(path, as_version=4)
    assert not any(c.get("outputs") for c in nb.cells if c.cell_type == "code"), \
        f"{path.name} is stored with outputs: clear them (they are made by running it)"
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}})
    client.execute()  # raises CellExecutionError, with the cell and its traceback, on any error
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.get("output_type") == "display_data" and "image/png" in o.get("data", {})]
    assert images, f"{path.name} drew no picture"
