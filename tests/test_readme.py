"""The README's example (a TOML scene and its run from Python) runs as written."""
import re

import pytest

from conftest import REPO


@pytest.mark.slow
def test_the_readme_example_runs_as_written(tmp_path, monkeypatch):
    text = (REPO / "README.md").read_text()
    scene = re.search(r"```toml\n(.*?)```", text, re.S).group(1)
    script = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    assert scene.startswith("# runs/mine.toml") and len(scene.splitlines()) + len(script.splitlines()) <= 20
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "mine.toml").write_text(scene)
    monkeypatch.chdir(tmp_path)
    printed = []
    namespace: dict = {"print": lambda *a: printed.append(a)}      # what the script prints, kept
    exec(compile(script, "README.md", "exec"), namespace)
    result = namespace["result"]
    assert (tmp_path / "results" / "mine" / "fields.xdmf").is_file()
    assert result.summary["dimension"] == 2 and result.summary["complete"]
    balance, outflow = printed[0]
    assert abs(balance) <= 1e-10 and outflow["rim"] > 0
