"""The ``speed`` suite: seconds per pair at 480x640 and peak memory growth, the same threads for everyone.

Methods run one after another in one process, so a later method's memory growth can read 0 where
an earlier one already raised the peak.
"""

from __future__ import annotations

import resource

import cv2
import numpy as np

from .data import astronaut
from .methods import Method, timed_match

REPEATS, QUICK_REPEATS = 5, 2


def _peak_memory_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def suite_speed(methods: dict[str, Method], quick: bool) -> list[dict]:
    """Median seconds per pair over :data:`REPEATS` (:data:`QUICK_REPEATS` if ``quick``) after a warm-up."""
    image0 = cv2.resize(astronaut(), (640, 480))
    image1 = cv2.warpAffine(image0, cv2.getRotationMatrix2D((320, 240), 10, 1.1), (640, 480))
    repeats = QUICK_REPEATS if quick else REPEATS
    rows = []
    for name, method in methods.items():
        before = _peak_memory_mib()
        if timed_match(method, image0, image1) is None:
            rows.append({"method": name, "error": "failed"})
            continue
        times = [timed_match(method, image0, image1).seconds for _ in range(repeats)]
        rows.append({"method": name, "seconds_per_pair": round(float(np.median(times)), 3),
                     "peak_memory_growth_mib": round(_peak_memory_mib() - before, 1)})
    return rows
