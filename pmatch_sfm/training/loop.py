"""The optimisation loop shared by pMIM pretraining and finetuning: resumable, logged, validated.

A run lives in one folder::

    last.pth     task state (model), optimizer, step and weight average: resumed automatically
    best.pth     the best model so far by the task's validation score (the trained weights or
                 their average, whichever scores higher)
    log.jsonl    one JSON object per logged step (losses, learning rate, speed) or validation

The batch of step ``k`` holds dataset items ``k * B ... (k + 1) * B - 1``; datasets draw item
``i`` from seed ``(seed, i)``, so a resumed run sees exactly the data an uninterrupted one would.

Several GPUs or machines: launch with ``torchrun`` (``WORLD_SIZE`` > 1 in the environment). Each
rank then takes its ``B`` items of a global batch of ``B * WORLD_SIZE``, gradients are averaged
by DistributedDataParallel, and rank 0 alone validates, logs and writes checkpoints. On GPUs the
BatchNorm statistics are synchronised across ranks (SyncBatchNorm, so that they are those of the
global batch); on CPUs (gloo), where PyTorch has no SyncBatchNorm, they are per rank. A run
resumes only with the same number of ranks.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset, Sampler
from tqdm import tqdm

from ..configuration import from_dict, load_config_file, load_json_config, to_dict
from ..model.checkpoint import read_checkpoint
from ..storage import check_output_folder
from ..strict_json import json_text
from .averaging import WeightAverage

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Schedule:
    """Optimisation settings common to every training stage.

    Attributes:
        steps: total optimisation steps of the run.
        batch_size: pairs per step.
        lr, warmup_steps: Adam learning rate, linearly warmed up; it decays linearly to 10% over
            the last ``decay_fraction`` of the run.
        grad_clip: maximum gradient norm.
        optimizer: ``"adam"`` or ``"adamw"`` (with ``weight_decay``).
        mixed_precision: bfloat16 autocast of the forward pass on CUDA (ignored on CPU).
        seed: seed of the data and of the loss sampling.
        checkpoint_every, log_every, validate_every: in steps.
        val_pairs: number of fixed validation pairs.
        workers: data-loading processes (0: in the training process).
        weight_average_decay: decay of an exponential moving average of the weights
            (:class:`averaging.WeightAverage`), validated next to them (0: none).
    """

    steps: int = 100_000
    batch_size: int = 4
    lr: float = 2e-4
    warmup_steps: int = 500
    decay_fraction: float = 0.2
    grad_clip: float = 1.0
    optimizer: str = "adam"
    weight_decay: float = 0.0
    mixed_precision: bool = False
    seed: int = 0
    checkpoint_every: int = 200
    log_every: int = 20
    validate_every: int = 1000
    val_pairs: int = 24
    workers: int = 0
    weight_average_decay: float = 0.0


# Settings that may change when a run is resumed. All but `steps` leave what is learned unchanged
# (the weight average never feeds back); a new `steps` extends (or shortens) the run and with it the
# learning-rate decay and the pMIM masking schedule, which are fractions of it.
RESUMABLE_CHANGES = frozenset({"steps", "workers", "checkpoint_every", "log_every", "validate_every",
                               "weight_average_decay"})


class Task(Protocol):
    """What a training stage supplies to :func:`train`."""

    dataset: Dataset

    def build(self, state: dict[str, Any] | None) -> nn.Module:
        """A fresh model (``state`` is ``None``) or the model saved by :meth:`state`."""

    def state(self, model: nn.Module) -> dict[str, Any]:
        """Everything needed to rebuild the model with :meth:`build`."""

    def loss(self, model: nn.Module, batch: dict[str, torch.Tensor], step: int,
             generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        """The training loss of a batch and the numbers to log."""

    def validate(self, model: nn.Module) -> dict[str, float]:
        """Validation metrics."""

    def score(self, metrics: dict[str, float]) -> float:
        """Higher is better: selects ``best.pth``."""

    def save_best(self, model: nn.Module, path: Path, metadata: dict[str, Any]) -> None:
        """Write the best model (in the format users load)."""


PRESET_DIR = Path(__file__).resolve().parent / "presets"


def load_stage_config(cls: type, stage: str, name_or_path: str | Path | None) -> Any:
    """The config of a training stage from a shipped preset name or a JSON file.

    ``name_or_path`` ``None`` gives ``cls()``; a name like ``"cpu-small"`` reads
    ``presets/{stage}-{name}.json``; anything else is read as a JSON or TOML (``.toml``) file.
    """
    if name_or_path is None:
        return cls()
    preset = PRESET_DIR / f"{stage}-{name_or_path}.json"
    if preset.is_file():
        return load_json_config(cls, preset)
    if not Path(name_or_path).is_file():
        names = sorted(p.stem.removeprefix(f"{stage}-") for p in PRESET_DIR.glob(f"{stage}-*.json"))
        raise FileNotFoundError(f"{name_or_path} is neither a {stage} preset ({names}) nor a config file")
    return load_config_file(cls, name_or_path)


def learning_rate(step: int, schedule: Schedule) -> float:
    """Linear warm-up, constant, then linear decay to 10% over the last ``decay_fraction``."""
    if step < schedule.warmup_steps:
        return schedule.lr * (step + 1) / schedule.warmup_steps
    decay_start = schedule.steps * (1 - schedule.decay_fraction)
    if step < decay_start:
        return schedule.lr
    progress = (step - decay_start) / max(schedule.steps - decay_start, 1)
    return schedule.lr * (1 - 0.9 * min(progress, 1.0))


def _check_resume(stored: dict[str, Any], config: Any) -> None:
    stored = to_dict(from_dict(type(config), stored, "the run's stored config"))  # fields added since: defaults
    current = to_dict(config)
    differing = sorted(k for k in set(stored) | set(current)
                       if k not in RESUMABLE_CHANGES and stored.get(k) != current.get(k))
    if differing:
        raise ValueError(f"the run folder holds a run with different settings {differing}; use a new folder "
                         f"or the same settings (only {sorted(RESUMABLE_CHANGES)} may change)")


class StepShards(Sampler[int]):
    """Dataset indices of steps ``start .. steps - 1`` for one rank.

    Each step's global batch has ``batch * world`` items; rank ``r`` takes items
    ``r * batch .. (r + 1) * batch - 1`` of it.
    """

    def __init__(self, start: int, steps: int, batch: int, rank: int = 0, world: int = 1) -> None:
        self.start, self.steps, self.batch, self.rank, self.world = start, steps, batch, rank, world

    def __iter__(self) -> Iterator[int]:
        for step in range(self.start, self.steps):
            first = (step * self.world + self.rank) * self.batch
            yield from range(first, first + self.batch)

    def __len__(self) -> int:
        return max(self.steps - self.start, 0) * self.batch


def _truncate_log(path: Path, step: int) -> None:
    """Drop log records past ``step``: a resumed run redoes those steps and logs them again."""
    if path.is_file():
        kept = [line for line in path.read_text().splitlines() if line and json.loads(line)["step"] <= step]
        path.write_text("".join(line + "\n" for line in kept))


def _lower_priority(worker_id: int) -> None:
    """Data workers yield the CPU to the optimisation step when both compete for cores."""
    os.nice(10)


def _optimizer(model: nn.Module, schedule: Schedule) -> torch.optim.Optimizer:
    if schedule.optimizer == "adam":
        return torch.optim.Adam(model.parameters(), lr=schedule.lr, weight_decay=schedule.weight_decay)
    if schedule.optimizer == "adamw":
        return torch.optim.AdamW(model.parameters(), lr=schedule.lr, weight_decay=schedule.weight_decay)
    raise ValueError(f"optimizer must be 'adam' or 'adamw', got {schedule.optimizer!r}")


def _distributed(device: str) -> tuple[int, int, str]:
    """``(rank, world size, device)``, initialising the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, device
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    if device.startswith("cuda"):
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
        torch.cuda.set_device(device)
    return dist.get_rank(), world, device


def synchronised_batchnorm(model: nn.Module, device: str) -> nn.Module:
    """``model`` with every BatchNorm a SyncBatchNorm on CUDA devices (unchanged elsewhere).

    The state dict keeps its keys, so checkpoints load into the plain model.
    """
    return nn.SyncBatchNorm.convert_sync_batchnorm(model) if device.startswith("cuda") else model


@dataclass
class _Run:
    """The mutable state of a run, which ``last.pth`` stores.

    Attributes:
        core: the bare model (validated and saved).
        model: ``core`` or its DistributedDataParallel wrapper (optimised).
        optimizer: its optimizer.
        average: the exponential moving average of the weights (rank 0 only), or ``None``.
        step: steps done.
        best_score: the task's score of ``best.pth`` so far.
    """

    core: nn.Module
    model: nn.Module
    optimizer: torch.optim.Optimizer
    average: WeightAverage | None
    step: int
    best_score: float


def _saved_state(last: Path, config: Any, world: int) -> dict[str, Any] | None:
    """``last.pth``'s content, checked against this launch's config and number of ranks (``None``: new run)."""
    if not last.is_file():
        return None
    saved = read_checkpoint(last)
    _check_resume(saved["train_config"], config)
    if saved.get("world_size", 1) != world:
        raise ValueError(f"{last} was trained on {saved.get('world_size', 1)} process(es), this launch has "
                         f"{world}: the global batch and data order would change; relaunch with as many")
    return saved


def _start(task: Task, schedule: Schedule, saved: dict[str, Any] | None, device: str, world: int,
           lead: bool) -> _Run:
    """The model, optimizer and weight average of a new or resumed run."""
    core = task.build(saved["model"] if saved else None).to(device).train()
    if world > 1:
        core = synchronised_batchnorm(core, device)
        model = DistributedDataParallel(core, device_ids=[torch.device(device).index] if device.startswith("cuda")
                                        else None)
    else:
        model = core
    optimizer = _optimizer(model, schedule)
    step, best_score = 0, -math.inf
    if saved is not None:
        optimizer.load_state_dict(saved["optimizer"])
        step, best_score = saved["step"], saved["best_score"]
    average = None
    if lead and schedule.weight_average_decay > 0:  # resumed, or started from the current weights
        average = WeightAverage(core, schedule.weight_average_decay, (saved or {}).get("weight_average"))
    return _Run(core, model, optimizer, average, step, best_score)


def _save_last(path: Path, run: _Run, task: Task, config: Any, world: int) -> None:
    """Write ``last.pth`` atomically (a kill mid-write leaves the previous one intact)."""
    partial = path.with_suffix(".pth.partial")
    torch.save({"model": task.state(run.core), "optimizer": run.optimizer.state_dict(), "step": run.step,
                "best_score": run.best_score, "world_size": world, "train_config": to_dict(config),
                "weight_average": run.average.state_dict() if run.average is not None else None}, partial)
    os.replace(partial, path)


def _loader(task: Task, schedule: Schedule, start: int, rank: int, world: int) -> DataLoader:
    """Batches of steps ``start`` to ``schedule.steps`` for this rank (see :class:`StepShards`)."""
    return DataLoader(task.dataset, batch_size=schedule.batch_size,
                      sampler=StepShards(start, schedule.steps, schedule.batch_size, rank, world),
                      num_workers=schedule.workers, persistent_workers=schedule.workers > 0,
                      worker_init_fn=_lower_priority if schedule.workers else None)


def _optimisation_step(run: _Run, task: Task, batch: dict[str, torch.Tensor], schedule: Schedule,
                       generator: torch.Generator, autocast: bool) -> tuple[dict[str, float], float]:
    """One step of ``run`` on ``batch``: the loss's log entries and the gradient norm before clipping."""
    for group in run.optimizer.param_groups:
        group["lr"] = learning_rate(run.step, schedule)
    with torch.autocast("cuda", dtype=torch.bfloat16, enabled=autocast):
        loss, logs = task.loss(run.model, batch, run.step, generator)
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(run.model.parameters(), schedule.grad_clip)
    run.optimizer.step()
    if run.average is not None:
        run.average.update(run.core)
    run.step += 1
    return logs, float(grad_norm)


def _validate(run: _Run, task: Task, best: Path, schedule: Schedule, config: Any) -> tuple[dict[str, Any], bool]:
    """Validate the trained weights (and their average); write ``best.pth`` if one beats it.

    Returns:
        The log entry, and whether ``best.pth`` was written.
    """
    candidates = {"trained": (run.core, task.validate(run.core))}
    if run.average is not None:
        candidates["average"] = (run.average.model, task.validate(run.average.model))
    entry = {"step": run.step, "validation": candidates["trained"][1],
             **({"validation_average": candidates["average"][1]} if run.average is not None else {})}
    for name, (_, metrics) in candidates.items():
        logger.info("step %d validation (%s weights) %s", run.step, name, metrics)
    name, (model_to_keep, metrics) = max(candidates.items(), key=lambda item: task.score(item[1][1]))
    if task.score(metrics) <= run.best_score:
        return entry, False
    run.best_score = task.score(metrics)
    task.save_best(model_to_keep, best, {
        "step": run.step, "validation": metrics, "weights": name,
        "weight_average_decay": schedule.weight_average_decay if name == "average" else None,
        "train_config": to_dict(config)})
    return entry, True


def _out_of_time(began: float, max_minutes: float | None, world: int, device: str) -> bool:
    """Whether ``max_minutes`` have passed since ``began``, agreed by every rank."""
    out_of_time = max_minutes is not None and time.perf_counter() - began > 60 * max_minutes
    if world > 1:  # every rank stops at the same step
        flag = torch.tensor(float(out_of_time), device=device)
        dist.all_reduce(flag)
        out_of_time = bool(flag.item() > 0)
    return out_of_time


def train(run_dir: Path, config: Any, task: Task, device: str, max_minutes: float | None = None) -> Path:
    """Run (or resume) the optimisation of ``task`` in ``run_dir``; returns ``best.pth``.

    ``config`` is the stage's full config (a :class:`Schedule` subclass), stored with the run so
    that resuming with different settings is refused.

    Raises:
        ValueError: ``run_dir`` is a file or cannot be a writable folder (the message names
            ``--run-dir``).
    """
    schedule: Schedule = config
    rank, world, device = _distributed(device)
    lead = rank == 0
    check_output_folder(run_dir, "--run-dir")
    last, best = run_dir / "last.pth", run_dir / "best.pth"
    run = _start(task, schedule, _saved_state(last, config, world), device, world, lead)
    generator = torch.Generator(device=device)
    autocast = schedule.mixed_precision and device.startswith("cuda")
    progress = tqdm(total=schedule.steps, initial=run.step, disable=not lead, unit="step", dynamic_ncols=True)
    began = window = time.perf_counter()
    if lead:
        _truncate_log(run_dir / "log.jsonl", run.step)
    with (run_dir / "log.jsonl").open("a") if lead else open(os.devnull, "w") as log:
        def record(entry: dict[str, Any]) -> None:
            log.write(json_text(entry) + "\n")
            log.flush()

        for batch in _loader(task, schedule, run.step, rank, world):
            step = run.step
            generator.manual_seed((schedule.seed * 1_000_003 + step) * world + rank)
            logs, grad_norm = _optimisation_step(run, task, {k: v.to(device, non_blocking=True)
                                                             for k, v in batch.items()}, schedule, generator, autocast)
            progress.update(1)
            progress.set_postfix(loss=f"{logs['total']:.3f}", refresh=False)
            if run.step % schedule.log_every == 0 and lead:
                seconds = (time.perf_counter() - window) / schedule.log_every
                window = time.perf_counter()
                record({"step": run.step, "lr": learning_rate(step, schedule), "grad_norm": grad_norm,
                        "seconds_per_step": seconds, **logs})
                logger.info("step %d loss %.4f (%.2f s/step)", run.step, logs["total"], seconds)
            if lead and (run.step % schedule.validate_every == 0 or run.step == schedule.steps):
                entry, improved = _validate(run, task, best, schedule, config)
                record(entry)
                if improved:
                    _save_last(last, run, task, config, world)  # keep last.pth's best score in step with best.pth
            out_of_time = _out_of_time(began, max_minutes, world, device)
            if lead and (run.step % schedule.checkpoint_every == 0 or run.step == schedule.steps or out_of_time):
                _save_last(last, run, task, config, world)
            if out_of_time:
                logger.info("stopping at step %d after %.0f minutes", run.step, max_minutes)
                break
    progress.close()
    return best
