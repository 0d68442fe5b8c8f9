"""The example notebooks (examples/*.ipynb) run top to bottom and are committed without outputs.

Each notebook is executed in a fresh Jupyter kernel (nbclient, the ``dev`` extra) with
``JAXASM_EXAMPLES_SMALL=1`` (its first cell shrinks the sizes) and ends with ``assert`` cells on
its own results, so a notebook whose numbers go wrong fails here, not only one that crashes.

The kernels compile with XLA's backend optimisation off (``--xla_backend_optimization_level=0``):
at these sizes compiling is nearly all of the time, and it halves the MJX compile of the PI²
notebook (measured on the 2-core VM: 18 s against 27-38 s); the programs compute the same.
"""

import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
NOTEBOOKS = sorted(EXAMPLES.glob("*.ipynb"))
EXPECTED = (
    "01_dmp_lasa",
    "02_pi2_own_task",
    "03_asm_failure_detection",
    "04_gp_calibration",
    "05_save_and_reload",
)
CELL_TIMEOUT = 300  # s; the slowest cell takes about 25 s on the 2-core VM


def kernel_env() -> dict:
    env = dict(os.environ, JAXASM_EXAMPLES_SMALL="1", MUJOCO_GL="egl")
    flags = env.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in flags:
        env["XLA_FLAGS"] = f"{flags} --xla_backend_optimization_level=0".strip()
    return env


def test_the_five_notebooks_are_there():
    assert tuple(p.stem for p in NOTEBOOKS) == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, "no code cells"
    for cell in code:
        assert cell.outputs == [] and cell.execution_count is None, (
            f"{path.name}: a code cell has outputs; clear them before committing"
        )
    assert "JAXASM_EXAMPLES_SMALL" in code[0].source, "the first cell must read the sizes"
    checks = [line for c in code[-2:] for line in c.source.splitlines()]
    assert any(line.startswith("assert ") for line in checks), (
        "the notebook must end with assert cells on its results"
    )
    assert "../shared" not in "".join(c.source for c in nb.cells)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path):
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        timeout=CELL_TIMEOUT,
        kernel_name="python3",
        resources={"metadata": {"path": str(EXAMPLES)}},
    )
    client.execute(env=kernel_env())  # raises CellExecutionError on a failing cell or assert
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
