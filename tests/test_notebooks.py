"""The notebooks under notebooks/ run top to bottom (CI sizes) and are committed without outputs.

Each notebook executes in a fresh kernel of this interpreter (`sys.executable`, so the installed fmplan
is the one imported) in a temporary working directory, with FMPLAN_NB_SIZE=ci. Any cell error fails the
test with the cell's traceback.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import nbclient  # the dev extra has nbclient, nbformat and ipykernel
import nbformat
import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT_S = 1200  # per cell; a shared CI machine compiles slowly


def _kernel_manager(tmp: Path):
    """A kernel manager whose kernel is this interpreter (a private kernelspec, not whatever 'python3' resolves to)."""
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager

    spec_dir = tmp / "kernels" / "fmplan-test"
    spec_dir.mkdir(parents=True)
    spec = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            "display_name": "fmplan test kernel", "language": "python"}
    (spec_dir / "kernel.json").write_text(json.dumps(spec))
    ksm = KernelSpecManager(kernel_dirs=[str(tmp / "kernels")], ensure_native_kernel=False)
    return KernelManager(kernel_name="fmplan-test", kernel_spec_manager=ksm)


def test_there_are_three_notebooks():
    assert [p.name for p in NOTEBOOKS] == [
        "01_push_planning.ipynb", "02_differentiable_planning.ipynb", "03_learning_stiffness.ipynb"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, "no code cells"
    for i, c in enumerate(code):
        assert c.outputs == [] and c.execution_count is None, f"code cell {i} has outputs (strip them)"
    assert nb.cells[0].cell_type == "markdown" and "Question" in nb.cells[0].source
    assert nb.cells[-1].cell_type == "markdown" and "What to look for" in nb.cells[-1].source
    assert 'os.environ.get("FMPLAN_NB_SIZE", "full")' in code[0].source


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_top_to_bottom(path, tmp_path, monkeypatch):
    monkeypatch.setenv("FMPLAN_NB_SIZE", "ci")
    work = tmp_path / "work"
    work.mkdir()
    nb = nbformat.read(path, as_version=4)
    km = _kernel_manager(tmp_path)
    client = nbclient.NotebookClient(nb, km=km, timeout=CELL_TIMEOUT_S,
                                     resources={"metadata": {"path": str(work)}})
    t0 = time.perf_counter()
    try:
        client.execute()  # raises CellExecutionError (with the cell's traceback) on any error
    finally:  # nbclient leaves a kernel it did not create running (it kept ~10 % of a core each until exit)
        if km.has_kernel:
            km.shutdown_kernel(now=True)
    elapsed = time.perf_counter() - t0
    last_code = [c for c in nb.cells if c.cell_type == "code"][-1]
    text = "".join(o.get("text", "") for o in last_code.outputs if o.get("output_type") == "stream")
    assert text.strip(), "the conclusion cell printed nothing"
    print(f"\n{path.name}: {elapsed:.1f} s wall\n{text.strip()}")  # shown with pytest -s
    figures = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert figures, "the notebook showed no figure"
