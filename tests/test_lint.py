"""Static checks: no unused names or imports, no syntax errors, no mutable defaults; no pickle."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent))
    if ruff is None:
        pytest.skip("ruff is not installed (it comes with the [test] extra)")
    proc = subprocess.run([ruff, "check", "src", "tests"], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_no_unsafe_loaders_in_the_package():
    """User files are never unpickled (DESIGN §3.5): ``torch.load`` only with
    ``weights_only=True`` on the same line (tensors only: the DINOv2 torch.hub checkpoints)."""
    unsafe = re.compile(r"pickle\.loads?\(|allow_pickle\s*=\s*True|yaml\.load\(|yaml\.unsafe_load")
    hits = [
        f"{path.relative_to(ROOT)}:{i}: {line.strip()}"
        for path in (ROOT / "src").rglob("*.py")
        for i, line in enumerate(path.read_text().splitlines(), 1)
        if unsafe.search(line) or ("torch.load(" in line and "weights_only=True" not in line)
    ]
    assert not hits, hits
