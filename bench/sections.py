"""The second stage's benchmark sections (:data:`bench.SECTIONS`), each run as
``python -m bench.<name>`` in a fresh process, its Markdown output kept for BENCHMARKS.md."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from . import SECTIONS

ROOT = Path(__file__).resolve().parent.parent


def run_section(name: str, quick: bool, timeout: float) -> dict:
    """{"name", "command", "markdown" (the module's stdout), "seconds"} or with "error"."""
    args = list(SECTIONS[name][2 if quick else 1])
    command = f"python -m bench.{name}" + "".join(f" {a}" for a in args)
    start = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", f"bench.{name}", *args], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=None, text=True,
                              timeout=timeout)  # its progress and errors go to our stderr
    except subprocess.TimeoutExpired:
        return {"name": name, "command": command, "error": f"timed out after {timeout:.0f} s"}
    out = {"name": name, "command": command, "seconds": time.perf_counter() - start}
    if proc.returncode != 0:
        out["error"] = (f"exit {proc.returncode} (its traceback went to stderr)\n"
                        f"{proc.stdout[-2000:]}")
    else:
        out["markdown"] = proc.stdout.strip()
    return out


def section_markdown(section: dict) -> str:
    """The section as it appears in BENCHMARKS.md: title, the command that made it, its tables."""
    title = SECTIONS.get(section["name"], (section["name"],))[0]
    head = [f"## {title}", "", f"`{section['command']}`"
            + (f" ({section['seconds']:.0f} s)" if "seconds" in section else ""), ""]
    if "error" in section:
        return "\n".join(head + ["**Not measured**: the run failed:", "", "```",
                                 section["error"].strip(), "```"])
    body = "\n".join(f"#{line}" if line.startswith("#") else line  # its headings one level down
                     for line in section["markdown"].splitlines())
    return "\n".join(head + [body])


def parse_sections(text: str) -> list[str]:
    """Comma-separated section names ("" or "none": none); unknown names raise ValueError."""
    names = [n.strip().lower() for n in text.split(",") if n.strip() and n.strip() != "none"]
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        raise ValueError(f"unknown section(s) {unknown}; choose from {list(SECTIONS)}")
    return names
