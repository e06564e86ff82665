"""The public API (docs/api.md): the names load lazily and the documented example runs."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import sparsedff

ROOT = Path(__file__).resolve().parents[1]


def _example() -> str:
    text = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    return re.search(r"```python\n(.*?)```", text, re.S).group(1)


def test_every_public_name_resolves_and_has_a_docstring():
    for name in sparsedff.__all__:
        value = getattr(sparsedff, name)
        if name not in ("__version__", "METHODS"):
            assert (value.__doc__ or "").strip(), name
    assert set(sparsedff.__all__) <= set(dir(sparsedff))


def test_an_unknown_name_is_an_attribute_error():
    try:
        sparsedff.no_such_name  # noqa: B018
    except AttributeError as exc:
        assert "no_such_name" in str(exc)
    else:
        raise AssertionError("expected AttributeError")


def test_import_is_light():
    code = "import sys, sparsedff; print(int('torch' in sys.modules), int('mujoco' in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["0", "0"]


def test_the_documented_example_runs(tmp_path):
    example = _example()
    assert len([line for line in example.splitlines() if line.strip()]) <= 10
    run = subprocess.run([sys.executable, "-c", example], cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-2000:]
    assert (tmp_path / "api" / "grasp.json").is_file() and (tmp_path / "api" / "model" / "config.json").is_file()
    success, reason = run.stdout.split()[:2]
    assert success == "True", run.stdout
def test_exports_and_all_agree():
    assert sparsedff.__all__ == ["__version__", *sparsedff._EXPORTS]
