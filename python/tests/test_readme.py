"""The README's Python example runs as written (from the repository root)."""

import re

import numpy as np

from conftest import REPO


def test_readme_python_example(monkeypatch):
    text = (REPO / "README.md").read_text()
    section = text.split("\n## Python\n", 1)[1].split("\n## ", 1)[0]
    example = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(REPO)
    scope = {}
    exec(compile(example, "README.md (Python example)", "exec"), scope)
    regs, model, w = scope["regs"], scope["model"], scope["w"]
    assert [r.status for r in regs] == ["ok", "ok"]
    assert regs[0].vertices.shape == (8844, 3) and regs[0].confidence.shape == (8844,)
    assert model.mean.shape == (8844, 3)
    assert w.shape == (388, 584, 2) and w.dtype == np.float32
