"""Where a result comes from: the commit of the code that produced it and the machine it ran on (every report,
training summary, ablation and benchmark names both)."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path


def source_commit() -> str:
    """The git commit of the code that runs (``+dirty`` when tracked files have changes), or ``unknown``."""
    here = Path(__file__).resolve().parent
    try:
        run = dict(capture_output=True, text=True, check=True, cwd=here)
        sha = subprocess.run(["git", "rev-parse", "HEAD"], **run).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], **run).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux), else what ``platform`` knows of it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    """The CPU model, its core count and the Python version: what every report names."""
    return f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}"
