"""The machine a figure was taken on, and timing a call: for benchmarks, profiling and reports."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _gpu_name() -> str | None:
    try:
        import torch

        if torch.cuda.is_available():
            return torch.cuda.get_device_name(0)
    except ImportError:
        pass
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=5)
        return out.stdout.strip().splitlines()[0] if out.returncode == 0 and out.stdout.strip() else None
    except (OSError, subprocess.SubprocessError):
        return None


def machine_info() -> dict:
    """CPU model, usable cores, memory and GPU (if any) of the machine a figure was taken on."""
    mem_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return {
        "cpu": _cpu_model(),
        "cores": len(os.sched_getaffinity(0)),
        "memory_gib": round(mem_gib, 1),
        "gpu": _gpu_name(),
        "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        # how busy the machine was when the figures were written (other jobs slow timings)
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def machine_line(info: dict | None = None) -> str:
    """One-line description for tables: ``CPU (N cores, M GiB), GPU``, and the load average when
    the result was written (older results have none)."""
    info = info or machine_info()
    gpu = info.get("gpu") or "no GPU"
    line = f"{info['cpu']} ({info['cores']} cores, {info['memory_gib']} GiB), {gpu}"
    load = info.get("load_average_1min")
    if load is not None:
        # the load includes the benchmark's own threads (ORB-SLAM3, training): busy is not proof of
        # other jobs; benchmarks that care note the load at their start
        busy = " (busy: by the benchmark itself or by other jobs)" if load > 0.75 * info["cores"] else ""
        line += f"; load average {load:.1f} when written{busy}"
    return line


def time_call(fn: Callable[[], object], repeats: int = 5, warmup: int = 1) -> dict:
    """Median, min and max wall time of ``fn()`` in seconds after ``warmup`` untimed calls.

    ``cpu_median_s`` is the median CPU time of the process (all threads) per call: on a shared,
    loaded machine it moves far less than the wall time.
    """
    return time_calls_in_turns({"": fn}, repeats, warmup)[""]


def time_calls_in_turns(fns: Mapping[str, Callable[[], object]], repeats: int = 5,
                        warmup: int = 1) -> dict[str, dict]:
    """``time_call``'s figures for each of ``fns``, called one after the other ``repeats`` times:
    on a shared machine whose speed moves, each sees the same moments, so their ratios hold."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {label: [] for label in fns}
    cpu: dict[str, list[float]] = {label: [] for label in fns}
    for _ in range(repeats):
        for label, fn in fns.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            fn()
            times[label].append(time.perf_counter() - start)
            cpu[label].append(time.process_time() - start_cpu)
    return {label: {"median_s": float(np.median(times[label])), "min_s": float(min(times[label])),
                    "max_s": float(max(times[label])), "repeats": repeats,
                    "cpu_median_s": float(np.median(cpu[label]))} for label in fns}
