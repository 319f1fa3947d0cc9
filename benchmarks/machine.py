"""The machine a benchmark ran on and the command that ran it, each in one line, for every table's JSON (and so
for the README's tables)."""

from __future__ import annotations

import os
import platform
import sys


def machine_description() -> str:
    """CPU model, core count and OS, e.g. ``'AMD EPYC 7B13, 2 cores, Linux-6.1-x86_64'``."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.machine()}"


def command_line(module: str, argv: list[str] | None = None) -> str:
    """The command that re-runs this benchmark: ``python -m MODULE`` and its arguments (``argv``, or the process's
    own when None)."""
    return f"python -m {module} " + " ".join(argv if argv is not None else sys.argv[1:])
