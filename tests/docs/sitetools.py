"""Helpers of the documentation tests (imported by their conftest and modules).

:data:`notebooks` is the site's own ``docs/hooks/pgm_notebooks.py`` (where executed copies
live, how they are made, and when they are fresh). A tool the tests need (mkdocs,
nbclient, Chromium) that is missing skips them with the reason, except under CI (``CI`` set),
where it fails them.
"""

from __future__ import annotations

import importlib
import os
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT / "docs" / "hooks") not in sys.path:
    sys.path.insert(0, str(ROOT / "docs" / "hooks"))
#: ``docs/hooks/pgm_notebooks.py``, shared with the site's hook.
notebooks = importlib.import_module("pgm_notebooks")


def require(condition: bool, reason: str) -> None:
    """Skip the test (fail it under CI) unless ``condition``."""
    if not condition:
        if os.environ.get("CI"):
            pytest.fail(f"{reason} (CI must install it: .ci/run)", pytrace=False)
        pytest.skip(reason)


def require_module(name: str, extra: str) -> None:
    """:func:`require` that module ``name`` imports."""
    try:
        __import__(name)
    except ImportError:
        require(False, f"{name} is not installed (pip install -e '.[{extra}]')")


def chromium() -> str | None:
    """The Chromium executable (Debian's ``chromium``), or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")
