"""The notebooks execute top to bottom at their small size (nbclient)."""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from mjx_picker import _compile_cache

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["quickstart.ipynb", "reproduce_tables.ipynb"])
def test_notebook_runs(name, monkeypatch, tmp_path):
    monkeypatch.setenv("MJX_PICKER_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(ROOT / "notebooks" / name, as_version=4)
    NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    if name == "reproduce_tables.ipynb":  # every committed result it shows is there
        assert "is not there yet" not in text, text[:2000]
    if name == "quickstart.ipynb":  # its kernel keeps compiled programs where the suite does, in the clone
        cache = "None" if _compile_cache.switched_off() else os.environ[_compile_cache.ENV_DIR]
        assert f"| compile cache: {cache}\n" in text, text[:2000]
