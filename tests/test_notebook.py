"""examples/tour.ipynb runs in a real Jupyter kernel (this venv's python) and shows what it says."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _outputs(cell) -> str:
    """Every text, LaTeX and HTML output of a cell, concatenated."""
    parts = []
    for out in cell.get("outputs", []):
        if out.get("output_type") == "stream":
            parts.append(out["text"])
        for key in ("text/plain", "text/latex", "text/html"):
            parts.append(out.get("data", {}).get(key, ""))
    return "\n".join(parts)


@pytest.mark.slow
def test_tour_notebook_runs_in_a_kernel_and_displays(tmp_path, monkeypatch):
    import nbformat
    from nbclient import NotebookClient

    # A kernelspec of this very interpreter, found through JUPYTER_PATH only (nothing installed for the user).
    prefix = tmp_path / "jupyter"
    subprocess.run(
        [sys.executable, "-m", "ipykernel", "install", "--prefix", str(prefix), "--name", "swarmshape-test"],
        check=True,
        capture_output=True,
    )
    monkeypatch.setenv("JUPYTER_PATH", str(prefix / "share" / "jupyter"))
    nb = nbformat.read(ROOT / "examples" / "tour.ipynb", as_version=4)
    work = tmp_path / "work"  # not the clone's root, where the source folder would shadow the installed package
    work.mkdir()
    NotebookClient(nb, kernel_name="swarmshape-test", timeout=600, resources={"metadata": {"path": str(work)}}).execute()

    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(not any(o.get("output_type") == "error" for o in c.outputs) for c in code)
    shown = [_outputs(c) for c in code]
    # The Region shows its objective in LaTeX: x1²/a² with a = 9/5 is 25 x1²/81.
    assert r"\frac{25 x_{1}^{2}}{81}" in shown[0] and r"\le 0" in shown[0]
    # The controller shows Δξ (7) as show --latex names it: 2 k_1 Δx_i max(0, f_1) with k_1 = 1/2 of the egg.
    assert r"\Delta \xi\;\text{(7)}" in shown[1] and r"\max\left(0, f_{1}\right)" in shown[1]
    assert r"\beta" in shown[2]  # the mass-damper's damping parameter in M, C, D, g
    assert "status ok" in shown[3] and "data:image/png;base64," in shown[3]  # the Result's HTML with its snapshots
    assert float(shown[4].strip()) >= 0.0
    # The Report's table, each check's status coloured (passed in green).
    assert "Verification of egg: passed" in shown[5]
    for name in ("regressor_identity", "skew_symmetry", "objective_conditions", "vdot_identity"):
        assert f"<code>{name}</code></td><td style='color:#070;font-weight:bold'>passed" in shown[5]
    assert "Makefile" in shown[6] and "main.c" in shown[6] and ".h'" in shown[6]  # the example, its build and the header
