"""The log of the invocations that fitted a study's results (``<name>.runs.json``): command,
start, git commit, machine, wall time, how many records each added."""

from __future__ import annotations

import json
import os
import platform
import subprocess
from pathlib import Path

import torch

from .config import ROOT


def read_log(path: Path) -> list[dict]:
    """The logged invocations (none if the file is missing or unreadable)."""
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return []


def log_invocation(path: Path, entry: dict, keep: bool) -> list[dict]:
    """Append ``entry`` to the log (or start the log afresh unless ``keep``); the new log."""
    log = (read_log(path) if keep else []) + [entry]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(log, indent=1) + "\n")
    return log


def git_commit() -> str:
    """HEAD of the repository, noting uncommitted changes (outside experiments/results, which
    a run itself rewrites)."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", ".",
                                ":(exclude)experiments/results"], cwd=ROOT,
                               capture_output=True, text=True, check=True).stdout.strip()
        return head + (" (working tree with uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> str:
    """OS, cores and CPU model, Python and torch versions, and the load average now."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = f"; load average {os.getloadavg()[0]:.1f} at the start"
    except OSError:
        load = ""
    return (f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores ({cpu}), "
            f"Python {platform.python_version()}, torch {torch.__version__}{load}")
