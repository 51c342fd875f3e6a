"""What a recorded run says about the machine it ran on (benchmarks, stress runs).

Timings and round-off both depend on the CPU: the compiled kernels are built for the
host CPU, and a chaotic run can follow another path on another one.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``) and, when llvmlite is installed, the CPU
    that Numba compiles for, e.g. ``"AMD EPYC (znver3)"``; ``platform.processor()`` elsewhere."""
    name = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    name = name or platform.processor() or platform.machine()
    try:
        import llvmlite.binding as llvm

        return f"{name} ({llvm.get_host_cpu_name()})"
    except Exception:  # llvmlite missing or too old: the model name alone
        return name


def pin_one_core() -> str:
    """Pin the process to the lowest CPU it may run on (a benchmark's timings on one core).

    Returns:
        ``"cpu N"``, or ``"not pinned"`` where the OS has no affinity call.
    """
    if hasattr(os, "sched_setaffinity"):
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"cpu {cpu}"
    return "not pinned"
