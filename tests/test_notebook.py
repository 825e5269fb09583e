"""analysis/notebooks/paper_figures.ipynb runs top to bottom (nbclient, kernel
python3) against a small real study file made by the test."""

from __future__ import annotations

from pathlib import Path

import h5py
import nbformat
import pytest
from helpers import PAPER, write_real_paper_study
from nbclient import NotebookClient

from fptmpc.store.read import text as stored_text

NOTEBOOK = Path(__file__).parents[1] / "analysis" / "notebooks" / "paper_figures.ipynb"

pytestmark = [pytest.mark.slow, pytest.mark.subprocess]


def test_paper_notebook_executes(tmp_path, monkeypatch):
    h5 = write_real_paper_study(tmp_path / "paper.h5", T=0.3)
    monkeypatch.setenv("FPTMPC_STUDY_FILE", str(h5))
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), \
        "commit the notebook without outputs"
    client = NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    client.execute()  # raises CellExecutionError on any failing cell

    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) == 3 * len(PAPER) + 1  # Figs. 2-25 and the small multiples
    text = "\n".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    with h5py.File(h5, "r") as f:
        status = list(stored_text(f["scenarios/status"]))
    counts = {s: status.count(s) for s in dict.fromkeys(status)}
    assert str(h5) in text and f"status: {counts}" in text
    assert "store level: full | runs: [('fresh', 'finished')]" in text
    assert "RMS(x - xN) of fast-loose-sharp:" in text  # the to_xarray() one-liner
    html = "\n".join(o["data"].get("text/html", "") for o in outputs if "data" in o)
    assert "rms_realized_nominal" in html and "fast-loose-sharp" in html  # the DataFrame
    markdown = "\n".join(o["data"].get("text/markdown", "") for o in outputs
                         if "data" in o)
    for name, st in zip(PAPER, status, strict=True):
        assert f"| {name} | {st} |" in markdown
        assert f"### {name} ({st})" in markdown
