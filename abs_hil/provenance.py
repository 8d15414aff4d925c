"""Which code and which machine produced a figure or a run: for run.json and the benches."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent


def code_commit() -> str | None:
    """The commit of the code that runs, `-dirty` with changes; None unless it runs from a
    git checkout of its own (as `make venv` installs it), not one that merely encloses an
    installed copy."""
    if not (_ROOT / ".git").exists():
        return None
    try:
        return subprocess.run(["git", "-C", str(_ROOT), "describe", "--always", "--dirty", "--abbrev=12"],
                              capture_output=True, text=True, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def provenance() -> dict:
    """run.json's `ran_on`: commit, Python, machine, system, host."""
    return {"commit": code_commit(), "python": platform.python_version(), "machine": platform.machine(),
            "system": f"{platform.system()} {platform.release()}", "host": platform.node()}


def machine_line() -> str:
    """A bench's machine, in one line, its CPU's model named: a run's CPU share differs by
    1.5-1.8 times between machines of one kind here (Intel Xeon, AMD EPYC)."""
    return (f"{platform.node()} {platform.machine()} ({cpu_model()}), {os.cpu_count()} cores, "
            f"Linux {platform.release()}, Python {platform.python_version()}")


def cpu_model() -> str:
    """The CPU's model name as the kernel gives it (/proc/cpuinfo), or the platform's word."""
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "CPU unknown"
