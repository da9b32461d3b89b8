"""The README's library example runs and says what the README says."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_python_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) == 1
    code = blocks[0]
    assert len([line for line in code.splitlines() if line.strip()]) <= 14
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert np.isclose(namespace["eq"].offset[2], -21.936, atol=1e-3)
    rays = namespace["rays"]
    assert 2.0e5 < rays.area < 3.5e5
    assert "21.936" in capsys.readouterr().out


def test_readme_commands_match_ci():
    text = README.read_text()
    ci = (README.parent / ".ci" / "run").read_text()
    assert "pip install torch==2.13.0" in text and "pip install torch==2.13.0" in ci
    assert "pip install -c constraints.txt -e '.[test]'" in text and "pip install -c constraints.txt -e '.[test]'" in ci
    assert "python -m pytest -q" in text and "python -m pytest -q" in ci
