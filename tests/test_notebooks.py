"""Execute every notebook under notebooks/ at a small size, and check that they are committed clean.

Each notebook is run top to bottom with nbclient in a fresh kernel, in a temporary working directory,
with ``MPLBACKEND=Agg``. A notebook keeps its sizes in one cell tagged ``parameters``; for the notebooks
listed in :data:`SMALL_PARAMETERS` the source of that cell is replaced by the small sizes given there
before execution (other notebooks run unchanged). Notebooks are picked up by glob, so a new notebook is
tested without editing this file.

The kernel runs the Python that runs pytest: the test writes a private ``python3`` kernel spec for
``sys.executable`` into a temporary ``JUPYTER_PATH`` directory, which takes precedence over the user's
and the environment's kernel specs and leaves the home directory untouched.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
ipykernel_kernelspec = pytest.importorskip("ipykernel.kernelspec")

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))

KERNEL_NAME = "python3"
TIMEOUT_S = 600

SMALL_PARAMETERS: dict[str, str] = {
    "04_model_forms.ipynb": "DURATION_S = 600.0\nOUTPUT_STEP_S = 60.0\nN_RANDOM = 10\nOFFSET_M = 0.5",
    "01_seed_scenario.ipynb": "DURATION_S = 600.0\nOUTPUT_STEP_S = 60.0",
    "03_gain_tuning.ipynb": "STEPS = 3\nHORIZON_S = 300.0",
    "02_monte_carlo.ipynb": "SAMPLES = 16\nDURATION_S = 600.0",
    "05_perturbed_leader.ipynb": "ORBITS = 0.1\nSAMPLES_PER_ORBIT = 100\nSTEPS = 2\nHORIZON_S = 300.0",
    "06_formation_design.ipynb": "ORBITS = 1\nSAMPLES_PER_ORBIT = 20\nN_SEPARATIONS = 5\nN_ECCENTRICITIES = 2\n"
                                 "SAMPLES = 16\nMC_ORBITS = 1",
    "07_flight_software.ipynb": "HORIZON_S = 200.0\nSTEPS = 2\nCONTINUOUS_STEPS = 2\nSAMPLES = 4",
}
"""Source of the ``parameters`` cell, per notebook file name, for the test run."""


def _ids(paths):
    return [p.name for p in paths]


@pytest.fixture(scope="session")
def kernel_dir(tmp_path_factory) -> Path:
    """A Jupyter data directory holding a ``python3`` kernel spec that launches ``sys.executable``."""
    data_dir = tmp_path_factory.mktemp("jupyter")
    ipykernel_kernelspec.write_kernel_spec(
        path=data_dir / "kernels" / KERNEL_NAME,
        overrides={"display_name": f"Python 3 ({sys.executable})"},
    )
    return data_dir


def _parameter_cells(nb):
    return [c for c in nb.cells if c.cell_type == "code" and "parameters" in c.metadata.get("tags", [])]


def test_notebooks_found():
    assert NOTEBOOKS, f"no notebooks under {NOTEBOOK_DIR}"


def test_small_parameters_name_existing_notebooks():
    names = {p.name for p in NOTEBOOKS}
    missing = sorted(set(SMALL_PARAMETERS) - names)
    assert not missing, f"SMALL_PARAMETERS names notebooks that do not exist: {missing}"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_notebook_runs(path: Path, tmp_path: Path, kernel_dir: Path, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    if path.name in SMALL_PARAMETERS:
        cells = _parameter_cells(nb)
        assert len(cells) == 1, f"{path.name}: expected one cell tagged 'parameters', found {len(cells)}"
        cells[0].source = SMALL_PARAMETERS[path.name]

    # The kernel inherits this environment: our kernel spec first, a non-interactive matplotlib.
    monkeypatch.setenv("JUPYTER_PATH", str(kernel_dir))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)

    client = nbclient.NotebookClient(
        nb,
        kernel_name=KERNEL_NAME,
        timeout=TIMEOUT_S,
        allow_errors=False,
        resources={"metadata": {"path": str(tmp_path)}},
    )
    try:
        client.execute()
    except nbclient.exceptions.CellExecutionError as err:
        pytest.fail(f"{path.name} failed:\n{err}", pytrace=False)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors, f"{path.name}: error outputs {[e.get('ename') for e in errors]}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_notebook_committed_without_outputs(path: Path):
    nb = nbformat.read(path, as_version=4)
    dirty = [
        i for i, c in enumerate(nb.cells)
        if c.cell_type == "code" and (c.get("outputs") or c.get("execution_count") is not None)
    ]
    assert not dirty, (
        f"{path.name}: code cells {dirty} have outputs or execution counts; strip them before committing "
        "(e.g. `jupyter nbconvert --clear-output --inplace`)"
    )
