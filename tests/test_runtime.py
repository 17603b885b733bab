"""The run's device and runtime: ``--device auto`` by default, the paper preset's GPU flags."""

from __future__ import annotations

import pytest
import torch

from dipole_trl.configs.run import TrainConfig, preset_config
from dipole_trl.runtime import resolve_device, resolve_memory_format, runtime_info
from dipole_trl.train import parse_config


def test_device_auto_is_the_default_and_picks_cuda_only_where_it_exists(monkeypatch):
    assert TrainConfig.device == "auto" and parse_config([]).device == "auto"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    with pytest.raises(ValueError, match="--device: got 'cuda', but torch sees no CUDA device"):
        resolve_device("cuda")
    with pytest.raises(ValueError, match="--device: got 'tpu7'"):
        resolve_device("tpu7")


def test_the_paper_preset_sets_bf16_autocast_cudnn_benchmark_and_tf32():
    paper = parse_config(["--preset", "paper"])
    assert (paper.precision, paper.cudnn_benchmark, paper.tf32) == ("auto", True, True)
    assert paper.device == "auto" and paper.batch_size == 128 and paper.total_steps == 250_000
    quick = parse_config(["--preset", "quick"])
    assert not quick.cudnn_benchmark and not quick.tf32
    assert preset_config("paper").policy.image_size == 256


def test_runtime_info_names_the_device_precision_layout_and_versions():
    info = runtime_info(torch.device("cpu"), torch.bfloat16, resolve_memory_format("auto", "cpu"))
    assert info["device"] == "cpu" and info["precision"] == "bf16"
    assert info["memory_format"] == "channels_last" and info["torch"] == torch.__version__
    assert info["cuda"] is None
