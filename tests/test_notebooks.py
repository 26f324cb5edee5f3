"""The notebooks run top to bottom in a real Jupyter kernel, and are stored without outputs.
(The experiments notebook runs in test_train_cli, on the run that the CLI test trains.)"""

import json

import pytest

from tests.notebook import NOTEBOOKS, run_notebook, text_output

ALL = sorted(NOTEBOOKS.glob("*.ipynb"))


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.name)
def test_notebook_is_stored_without_outputs(path):
    nb = json.loads(path.read_text())
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert code, f"{path.name} has no code cells"
    for c in code:
        assert not c.get("outputs") and c.get("execution_count") is None, f"{path.name} stores outputs"


def test_environment_notebook_runs_in_a_kernel(tmp_path):
    out = text_output(run_notebook("environment.ipynb", tmp_path))
    assert "completion_rate" in out


def test_topology_notebook_runs_in_a_kernel(tmp_path):
    out = text_output(run_notebook("topology.ipynb", tmp_path))
    # two full turns of the tip pair: four crossings of one sign; going back cancels them; the
    # braid relation s1 s2 s1 = s2 s1 s2 makes the notebook's two words equal
    assert "word [-1, -1, -1, -1] |Br| = 4 overflow False" in out and "there and back: []" in out
    assert "\nTrue (" in out and "0.00 turns: Lk = +0.000" in out
