"""Shared set-up of the benchmark scripts: quiet depthai, a private cache, medians."""

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ["DEPTHAI_TELEMETRY"] = "0"
os.environ["DEPTHAI_PROTOCOL"] = "usb"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def private_cache() -> str:
    """A fresh cache folder, so a 'first load' really is one."""
    path = tempfile.mkdtemp(prefix="retarget-bench-")
    os.environ["RETARGET_CACHE"] = path
    return path


def median_time(fn, repeats=5):
    """Median wall time of `fn()` in seconds, and its last result."""
    times, result = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), result
