"""Tests of the Diffusion Policy / DP3 zarr import (function, command, bad stores)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
import zarr

from dipole_trl.data import ZarrImportError, import_zarr, load_demonstrations, read_metadata
from dipole_trl.data import writer as writer_module
from dipole_trl.keys import (
    ACTION_KEY,
    DEPTH_KEY,
    POINT_CLOUD_KEY,
    POINT_COLOR_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)

ENDS = [4, 10, 15]
H, W, NP = 6, 8, 12


def _store(path, *, drop=(), state_rows=None, nan_action_row=None, ends=ENDS):
    s = ends[-1]
    rows = np.arange(s, dtype=np.float32)
    arrays = {
        "img": (np.arange(s)[:, None, None, None] + np.zeros((1, H, W, 3))).astype(np.uint8),
        "depth": (1.0 + rows[:, None, None] / 100 + np.zeros((1, H, W))).astype(np.float32),
        "point_cloud": np.concatenate(
            [rows[:, None, None] + np.zeros((1, NP, 3)), np.full((s, NP, 3), 255.0)], -1
        ).astype(np.float32),
        "state": np.stack([rows, -rows], -1),
        "action": np.stack([rows, 2 * rows, 3 * rows], -1),
    }
    if state_rows is not None:
        arrays["state"] = arrays["state"][:state_rows]
    if nan_action_row is not None:
        arrays["action"][nan_action_row, 1] = np.nan
    root = zarr.open_group(str(path), mode="w")
    data, meta = root.create_group("data"), root.create_group("meta")
    for name, value in arrays.items():
        if name not in drop:
            data.create_array(name, data=value, chunks=(4, *value.shape[1:]))
    if "episode_ends" not in drop:
        meta.create_array("episode_ends", data=np.asarray(ends, dtype=np.int64))
    return path


def test_import_round_trip(tmp_path):
    src = _store(tmp_path / "demo.zarr")
    assert import_zarr(src, tmp_path / "ds", progress=False) == 3
    meta = read_metadata(tmp_path / "ds")
    assert meta["episode_ends"] == ENDS and meta["info"]["source"].endswith("demo.zarr")
    rb = load_demonstrations(tmp_path / "ds", horizon=2)
    ep = rb.episode(1)  # rows 4..10
    rows = torch.arange(4, 10, dtype=torch.float32)
    assert ep[RGB_KEY].shape == (6, 3, H, W) and ep[RGB_KEY].dtype == torch.uint8
    assert torch.equal(ep[RGB_KEY][:, 2, 0, 0], rows.to(torch.uint8))
    assert torch.allclose(ep[DEPTH_KEY][:, 0, 0], 1 + rows / 100)
    assert torch.equal(ep[POINT_CLOUD_KEY][:, 0, 0], rows) and ep[POINT_CLOUD_KEY].shape == (
        6,
        NP,
        3,
    )
    assert torch.equal(ep[POINT_COLOR_KEY], torch.ones(6, NP, 3))  # 255 -> 1.0
    assert torch.equal(ep[PROPRIO_KEY][:, 1], -rows)
    assert torch.equal(ep[ACTION_KEY][:, 2], 3 * rows)
    assert rb.normalizer_stats()[ACTION_KEY]["max"].tolist() == [14.0, 28.0, 42.0]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"drop": ("action",)}, r"array data/action is missing"),
        ({"drop": ("episode_ends",)}, r"array meta/episode_ends is missing"),
        ({"drop": ("img", "depth", "point_cloud")}, r"no observation array"),
        (
            {"state_rows": 12},
            r"array data/state has 12 rows, meta/episode_ends needs 15: episode 2 \(rows 10..15\)",
        ),
        (
            {"nan_action_row": 6},
            r"array data/action is not finite \(NaN or inf\) in episode 1 at step 2 \(row 6\)",
        ),
        ({"ends": [4, 4, 15]}, r"meta/episode_ends: episode 1 has length 0"),
    ],
)
def test_bad_stores_are_refused_naming_array_and_episode(tmp_path, kwargs, message):
    src = _store(tmp_path / "bad.zarr", **kwargs)
    with pytest.raises(ZarrImportError, match=message):
        import_zarr(src, tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists()  # checked before anything is written


def test_interrupted_import_resumes(tmp_path, monkeypatch):
    src = _store(tmp_path / "demo.zarr")
    real = writer_module.DemonstrationWriter.add_episode

    def fail_on_third(self, episode, **kw):
        if self.num_episodes == 2:
            raise KeyboardInterrupt
        return real(self, episode, **kw)

    monkeypatch.setattr(writer_module.DemonstrationWriter, "add_episode", fail_on_third)
    with pytest.raises(KeyboardInterrupt):
        import_zarr(src, tmp_path / "ds", progress=False)
    assert read_metadata(tmp_path / "ds")["num_episodes"] == 2
    monkeypatch.setattr(writer_module.DemonstrationWriter, "add_episode", real)
    assert import_zarr(src, tmp_path / "ds", progress=False) == 3
    rb = load_demonstrations(tmp_path / "ds", horizon=2)
    assert torch.equal(rb.storage.get(torch.arange(15))[ACTION_KEY][:, 0], torch.arange(15.0))


def test_command_line(tmp_path):
    src = _store(tmp_path / "demo.zarr")
    ok = subprocess.run(
        [sys.executable, "-m", "dipole_trl.data.import_zarr", str(src), str(tmp_path / "ds")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ok.returncode == 0, ok.stderr
    assert "3/3" in ok.stderr  # the progress bar
    assert read_metadata(tmp_path / "ds")["num_episodes"] == 3
    bad = _store(tmp_path / "bad.zarr", drop=("state",))
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "dipole_trl.data.import_zarr",
            str(bad),
            str(tmp_path / "ds2"),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and "data/state is missing" in out.stderr
