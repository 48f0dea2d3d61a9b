"""The machine a benchmark ran on, for its JSON record (the card for CUDA, the CPU otherwise)."""

from __future__ import annotations

import os
import platform


def cpu_name() -> str:
    """The CPU model and its core count, e.g. "Intel(R) Xeon(R) Processor (2 cores)"."""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} cores)"
    except OSError:
        pass
    return platform.processor() or "cpu"


def card_name(device: str) -> str:
    """The GPU's name for a "cuda:N" device, the CPU's otherwise."""
    if device.startswith("cuda"):
        import warp as wp

        return wp.get_device(device).name
    return cpu_name()
