"""Checking the torch device the user names."""

import pytest
import torch

from pmatch_sfm.devices import resolve_device


@pytest.fixture
def gpus(monkeypatch):
    """Pretend that this torch build has CUDA and ``count`` GPUs (``gpus(count)``)."""
    def pretend(count: int) -> None:
        monkeypatch.setattr(torch.cuda, "is_available", lambda: count > 0)
        monkeypatch.setattr(torch.cuda, "device_count", lambda: count)
        monkeypatch.setattr(torch.version, "cuda", "12.1")
    return pretend


@pytest.mark.parametrize("device", ["foo", "cuda:x", "", "meta", "CPU"])
def test_unknown_devices_say_what_to_use(device):
    with pytest.raises(ValueError, match=f"unknown device '{device}'; use cpu, cuda, cuda:N or mps"):
        resolve_device(device)


def test_cuda_without_cuda_says_why_and_to_use_the_cpu(monkeypatch, gpus):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.version, "cuda", None)
    with pytest.raises(ValueError, match=r"--device cuda: CUDA is not available on this machine \(torch .* is built "
                                         r"without CUDA\); use --device cpu"):
        resolve_device("cuda")
    gpus(0)
    with pytest.raises(ValueError, match=r"--device cuda:0: CUDA is not available on this machine \(no GPU found\)"):
        resolve_device("cuda:0")


def test_a_cuda_index_beyond_the_gpus_says_how_many_there_are(gpus):
    gpus(2)
    assert resolve_device("cuda:1") == "cuda:1" and resolve_device("cuda") == "cuda" and resolve_device(None) == "cuda"
    with pytest.raises(ValueError, match="--device cuda:2: this machine has 2 CUDA device"):
        resolve_device("cuda:2")


def test_the_cpu_and_no_choice_need_no_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("cpu") == "cpu" and resolve_device("cpu:0") == "cpu:0" and resolve_device(None) == "cpu"
