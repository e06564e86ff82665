"""Headless Chromium for the tests (Debian's, installed by ``setup.sh pytest``): the flags that
make it start on a machine with no network and no GPU, and the page loads the tests use."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None and os.environ.get("CI"):
    raise RuntimeError("CI needs headless Chromium for the browser tests (setup.sh pytest installs it)")

#: Skips a test (or a module, as ``pytestmark``) where no Chromium is installed.
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium (run the tests through ./setup.sh pytest)")

FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1000,700", "--hide-scrollbars"]

#: The network blocked but for the loopback: every other host name resolves to nothing and
#: every other connection goes to a proxy that is not there (a page that fetches anything from
#: the network shows it broken).
OFFLINE = ["--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1", "--proxy-server=http://127.0.0.1:9"]

#: The page's console written to Chromium's stderr (lines with ``CONSOLE``).
CONSOLE = ["--enable-logging=stderr", "--v=0"]


def run_chromium(url: str, *flags: str, budget_ms: int = 15000, timeout_s: float = 180) -> subprocess.CompletedProcess:
    """Run headless Chromium on ``url`` with ``flags`` for ``budget_ms`` of virtual time."""
    assert CHROMIUM is not None
    return subprocess.run([CHROMIUM, *FLAGS, f"--virtual-time-budget={budget_ms}", *flags, url], capture_output=True,
                          text=True, timeout=timeout_s)


def chromium(url: str, *flags: str, budget_ms: int = 15000, timeout_s: float = 180) -> str:
    """:func:`run_chromium`'s stdout."""
    return run_chromium(url, *flags, budget_ms=budget_ms, timeout_s=timeout_s).stdout


def body_attributes(url: str, *flags: str, budget_ms: int = 15000) -> dict[str, str]:
    """The ``data-*`` attributes of the loaded page's ``<body>`` (``--dump-dom``; a probe script
    in the page writes its findings there)."""
    dom = chromium(url, "--dump-dom", *flags, budget_ms=budget_ms)
    body = re.search(r"<body([^>]*)>", dom)
    assert body, "the page did not load"
    return dict(re.findall(r'data-([a-z]+)="([^"]*)"', body.group(1)))


def screenshot(url: str, path: Path, *flags: str, budget_ms: int = 15000) -> np.ndarray:
    """An (H, W, 3) screenshot of ``url`` after ``budget_ms`` of virtual time (also saved at ``path``)."""
    chromium(url, f"--screenshot={path}", *flags, budget_ms=budget_ms)
    assert Path(path).is_file(), "no screenshot was taken"
    return np.asarray(Image.open(path).convert("RGB"))


def with_probe(page: Path, probe: str, out: Path) -> str:
    """The URL of a copy of ``page`` with the ``probe`` script first in its ``<head>``."""
    out.write_text(page.read_text(encoding="utf-8").replace("<head>", "<head>" + probe, 1), encoding="utf-8")
    return out.resolve().as_uri()
