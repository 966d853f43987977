"""The README's short example runs as printed, on the file it imports (shipped with the package)."""

from __future__ import annotations

import re
import warnings

from conftest import REPO


def test_readme_example_runs_on_the_file_it_imports(tmp_path, monkeypatch, capsys):
    text = (REPO / "README.md").read_text()
    section = text.split("## A short example", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert "grainlearning_file(" in code and "read_table(path" in code  # it reads the file it names
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "given by the caller (Li & Wang (1998))" in out and "calibration test: drained test GL-0.5MPa" in out
    assert (tmp_path / "study.nc").stat().st_size > 0 and (tmp_path / "study.html").stat().st_size > 0
