"""Two CPU ranks (gloo) train in lock-step through the shared loop, as under torchrun."""

import os
import socket
from pathlib import Path

import torch
import torch.multiprocessing as mp

from pmatch_sfm.synthetic.homography_pairs import HomographyConfig
from pmatch_sfm.training import finetune as ft
from pmatch_sfm.training.loop import StepShards
from tests.conftest import textured_image


def test_step_shards_split_each_global_batch():
    assert list(StepShards(1, 3, 2, rank=0, world=2)) == [4, 5, 8, 9]
    assert list(StepShards(1, 3, 2, rank=1, world=2)) == [6, 7, 10, 11]
    assert len(StepShards(1, 3, 2, rank=1, world=2)) == 4


def _rank(rank: int, port: int, run_dir: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE="2", RANK=str(rank),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    ft.photo_files = lambda split: [Path(f"{split}.png")]
    ft.load_photos = lambda files, max_side=1280: [textured_image(160, 200, seed=1)]
    config = ft.FinetuneConfig(steps=2, batch_size=1, warmup_steps=1, log_every=1, validate_every=2, val_pairs=1,
                               checkpoint_every=1, scene_fraction=0.0, homography=HomographyConfig(image_size=(32, 32)))
    ft.finetune(Path(run_dir), config, device="cpu")
    torch.distributed.destroy_process_group()


def test_two_ranks_train_and_rank_zero_saves(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.start_processes(_rank, args=(port, str(tmp_path)), nprocs=2, start_method="fork")
    saved = torch.load(tmp_path / "last.pth", weights_only=True)
    assert saved["step"] == 2
    lines = (tmp_path / "log.jsonl").read_text().splitlines()
    assert len([line for line in lines if '"total"' in line]) == 2  # rank 0 logs alone


def test_batchnorm_is_synchronised_on_gpus_only_and_checkpoints_keep_their_keys(small_model):
    from torch import nn

    from pmatch_sfm.model.pmatch import PMatch
    from pmatch_sfm.training.loop import synchronised_batchnorm

    keys = set(small_model.state_dict())
    assert synchronised_batchnorm(small_model, "cpu") is small_model
    synced = synchronised_batchnorm(PMatch.from_checkpoint_dict(small_model.checkpoint_dict(), "test"), "cuda:0")
    kinds = {type(m) for m in synced.modules()}
    assert nn.SyncBatchNorm in kinds and nn.BatchNorm2d not in kinds
    assert set(synced.state_dict()) == keys
    reloaded = PMatch.from_checkpoint_dict(synced.checkpoint_dict(), "synced")
    assert {type(m) for m in reloaded.modules()} >= {nn.BatchNorm2d}
