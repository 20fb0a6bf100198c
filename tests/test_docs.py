"""The documentation site (mkdocs.yml): it builds with warnings as errors, and its API
reference has every module of the packages."""

from __future__ import annotations

import pkgutil
import re
import subprocess
import sys

from tests.common import ROOT


def test_the_docs_build_with_no_warning(tmp_path):
    """mkdocs build --strict: a docstring griffe cannot read, a broken link or a page left
    out of the nav fails the build."""
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "WARNING" not in r.stderr, r.stderr[-3000:]
    page = (tmp_path / "api" / "controller" / "index.html").read_text()
    assert "compute_metrics" in page  # the docstrings rendered


def test_the_api_reference_lists_every_module():
    for package in ("controller", "twin", "hardware"):
        modules = sorted(
            m.name for m in pkgutil.walk_packages([str(ROOT / package)], f"{package}.")
        )
        page = (ROOT / "docs" / "api" / f"{package}.md").read_text()
        assert re.findall(r"^::: (\S+)$", page, re.M) == modules, package
