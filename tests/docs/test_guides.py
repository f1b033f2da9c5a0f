"""The documentation's code runs: the code a reader copies is the code that is tested.

Each how-to guide (``docs/how-to/*.md``, which must have code to run) and each other page of
``docs/`` with code to run is one test. Its fenced ``python`` and ``bash`` blocks run in order
as one script, in a fresh interpreter and an empty temporary folder (the ``pgm`` command on
``PATH``): the Python blocks share their variables, a ``bash`` block runs where it stands.
Blocks fenced as anything else (``console`` for commands to type, ``text``, ``toml``...) are
shown, not run. The pages check their own claims with ``assert``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from sitetools import ROOT

DOCS = ROOT / "docs"
GUIDES = sorted(p for p in (DOCS / "how-to").glob("*.md") if p.name != "index.md")
#: Seconds one guide may run.
TIMEOUT = 300
_FENCE = re.compile(r"^(?P<indent>[ \t]*)```(?P<lang>[\w-]*)[^\n]*\n(?P<body>.*?)^(?P=indent)```",
                    re.M | re.S)


def blocks(text: str) -> list[tuple[str, str]]:
    """The ``(language, code)`` of each fenced block, in order, dedented by its fence."""
    out = []
    for match in _FENCE.finditer(text):
        indent = len(match["indent"])
        code = "".join(line[indent:] for line in match["body"].splitlines(keepends=True))
        out.append((match["lang"], code))
    return out


def script(text: str, bash: bool = True) -> str:
    """One Python script that runs a guide's ``python`` blocks and, in place, its ``bash``
    blocks (failing on the first failing command; ``bash=False``: Python blocks only)."""
    parts = ["import subprocess as _subprocess"]
    for lang, code in blocks(text):
        if lang == "python":
            parts.append(code)
        elif lang == "bash" and bash:
            parts.append(f"_subprocess.run(['bash', '-euo', 'pipefail', '-c', {code!r}], "
                         f"check=True)")
    return "\n".join(parts)


def test_blocks_are_found_in_order():
    """The extraction itself: languages, order, indented fences, and a block that runs."""
    text = ("# t\n```python\nx = 1\n```\n\n```text\nnot run\n```\n"
            "- item\n\n    ```bash\n    echo $((1 + 1))\n    ```\n```python\nassert x == 1\n```\n")
    assert blocks(text) == [("python", "x = 1\n"), ("text", "not run\n"),
                            ("bash", "echo $((1 + 1))\n"), ("python", "assert x == 1\n")]
    done = subprocess.run([sys.executable, "-c", script(text)], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout == "2\n", done.stderr
    failing = subprocess.run([sys.executable, "-c", script("```bash\nfalse\n```\n")],
                             capture_output=True, text=True)
    assert failing.returncode != 0


def runnable(path: Path) -> bool:
    return any(lang in ("python", "bash") for lang, _ in blocks(path.read_text(encoding="utf-8")))


#: The README's Python blocks run too (its bash blocks set up a machine, which the test run
#: has already done).
README = ROOT / "README.md"
PAGES = GUIDES + sorted(p for p in DOCS.rglob("*.md") if p not in GUIDES and runnable(p)) + [
    README]


def test_every_guide_has_code_to_run():
    assert GUIDES
    empty = [g.name for g in GUIDES if not runnable(g)]
    assert not empty, f"how-to guides without a python or bash block: {empty}"


@pytest.mark.parametrize("page", PAGES, ids=[p.relative_to(ROOT).as_posix() for p in PAGES])
def test_page_code_runs(page: Path, tmp_path: Path):
    guide = page.relative_to(ROOT)
    code = script(page.read_text(encoding="utf-8"), bash=page != README)
    (tmp_path / "guide.py").write_text(code, encoding="utf-8")
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
               MPLBACKEND="Agg")
    done = subprocess.run([sys.executable, "guide.py"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert done.returncode == 0, (f"{guide} failed (its code is in "
                                  f"{tmp_path / 'guide.py'}):\n{done.stdout[-3000:]}\n"
                                  f"{done.stderr[-6000:]}")
