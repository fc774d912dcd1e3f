"""``stages.json``: which stages of a run are done, recognised by a fingerprint of their inputs."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ...strict_json import write_json

logger = logging.getLogger(__name__)


def stage_fingerprint(*parts: Any) -> str:
    """A short hash of JSON-able ``parts``: a stage's settings and the fingerprints of its inputs."""
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


class StageRecord:
    """``stages.json``: fingerprints of finished stages, and wall time of the stages of this run."""

    def __init__(self, output: Path, overwrite: bool):
        self.path = output / "stages.json"
        self.done: dict[str, str] = {}
        if self.path.exists() and not overwrite:
            try:
                self.done = json.loads(self.path.read_text())
            except json.JSONDecodeError:
                logger.warning("%s is corrupt; every stage runs again", self.path)
        self.seconds: dict[str, float] = {}

    def run(self, name: str, fingerprint: str, outputs: list[Path], work: Callable[[], Any],
            is_intact: Callable[[], bool] | None = None) -> bool:
        """Run ``work`` unless the stage is done with this fingerprint; True if it ran.

        Args:
            name: the stage.
            fingerprint: its settings and inputs.
            outputs: files a finished stage leaves; the stage runs again if one is missing.
            work: what the stage does.
            is_intact: checks a finished stage's outputs in depth; the stage runs again if false.

        Returns:
            Whether ``work`` ran.
        """
        if (self.done.get(name) == fingerprint and all(p.exists() for p in outputs)
                and (is_intact is None or is_intact())):
            logger.info("%s: done earlier, skipped", name)
            self.seconds[name] = 0.0
            return False
        self.done.pop(name, None)
        self._save()
        start = time.perf_counter()
        work()
        self.seconds[name] = round(time.perf_counter() - start, 3)
        self.done[name] = fingerprint
        self._save()
        return True

    def _save(self) -> None:
        tmp = self.path.with_suffix(".tmp")
        write_json(tmp, self.done)
        os.replace(tmp, self.path)
