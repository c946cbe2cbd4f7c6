"""Executes notebooks/inspect_datasets.ipynb with nbclient (kernel python3 from this venv)."""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOK = Path(__file__).resolve().parents[2] / "notebooks" / "inspect_datasets.ipynb"


def test_inspect_datasets_notebook_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("CORKIT_NOTEBOOK_ROOT", str(tmp_path / "datasets"))
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "toy-demos@v2" in text
    # the per-kind summary spells the kinds and the violations as the CLI does
    lines = text.splitlines()
    header = next(i for i, ln in enumerate(lines) if ln.split()[:4] == ["return", "cost", "CV", "success"])
    kinds = [ln.split()[0] for ln in lines[header + 2:header + 4]]  # below the 'expert' index line
    assert kinds == ["reward", "safe"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "the return-vs-cost plot is missing"
    # the notebook really wrote two versions where it was told to
    from corkit.datasets import load

    ds = load("toy-demos", tmp_path / "datasets")
    assert ds.version == 2 and sorted(set(ds.episodes.expert)) == ["reward_expert", "safe_expert"]


def test_the_documented_command_runs_the_notebook(tmp_path):
    """README: `jupyter execute notebooks/inspect_datasets.ipynb` (nbclient's CLI, in [dev])."""
    import os
    import shutil
    import subprocess
    import sys

    jupyter = Path(sys.executable).parent / "jupyter"
    if not jupyter.exists():
        jupyter = shutil.which("jupyter")
    assert jupyter, "the [dev] install provides the jupyter command (nbclient)"
    env = {**os.environ, "CORKIT_NOTEBOOK_ROOT": str(tmp_path / "datasets")}
    res = subprocess.run([str(jupyter), "execute", str(NOTEBOOK)], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    from corkit.datasets import load

    assert load("toy-demos", tmp_path / "datasets").version == 2
