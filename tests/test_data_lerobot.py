"""LeRobot import: v2.1 and v3.0 layouts written here by pyarrow and PyAV.

The v3.0 dataset keeps three episodes in one data parquet and one mp4 per camera (H.264
colour, lossless 16-bit FFV1 depth), as LeRobot's v3 writer does; the v2.1 one has a
parquet and an mp4 per episode and a non-square camera.
"""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

pq = pytest.importorskip("pyarrow.parquet")
pa = pytest.importorskip("pyarrow")
av = pytest.importorskip("av")
pytest.importorskip("cv2")

from _import_utils import WORKSPACE, camera, floor_depth, smoke_train  # noqa: E402

from dipole_trl import make_policy  # noqa: E402
from dipole_trl.data import load_demonstrations, read_metadata  # noqa: E402
from dipole_trl.data.importers import (  # noqa: E402
    DatasetImportError,
    check_policy_inputs,
    import_lerobot,
)
from dipole_trl.data.importers.lerobot import default_mapping, parse_mapping  # noqa: E402
from dipole_trl.keys import ACTION_KEY, POINT_CLOUD_KEY, PROPRIO_KEY, RGB_KEY  # noqa: E402
from dipole_trl.transforms.frame_ops import square_resize  # noqa: E402

FPS = 10
S = 32
N = 64
LENGTHS = (5, 7, 6)


def _frames(length: int, h: int, w: int, episode: int) -> np.ndarray:
    """Smooth frames (codec friendly), each step a different brightness: wrong frames show."""
    yy, xx = np.mgrid[0:h, 0:w]
    out = []
    for t in range(length):
        base = 20 + 7 * (t + 8 * episode)  # unique per frame; < 208, no value wraps past 255
        img = np.stack([xx * 48 // w + base, yy * 48 // h + base, np.full_like(xx, base)], -1)
        out.append(img.astype(np.uint8))
    return np.stack(out)


def _write_video(path, frames, *, depth=False):
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as c:
        s = c.add_stream("ffv1" if depth else "libx264", rate=FPS)
        s.width, s.height = frames.shape[2], frames.shape[1]
        s.pix_fmt = "gray16le" if depth else "yuv420p"
        if not depth:
            s.options = {"crf": "18"}
        for f in frames:
            vf = av.VideoFrame.from_ndarray(f, format="gray16le" if depth else "rgb24")
            for p in s.encode(vf):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def _arrays(episode: int, length: int, *, nan_at=None):
    action = np.zeros((length, 4), np.float32)
    action[:, 0] = episode
    action[:, 1] = np.arange(length)
    if nan_at is not None:
        action[nan_at, 2] = np.nan
    state = np.full((length, 3), 0.5 * episode, np.float32)
    return action, state


FEATURES = {
    "observation.images.front": {"dtype": "video", "shape": [S, S, 3], "names": ["height", "width", "channels"]},
    "observation.images.front_depth": {
        "dtype": "video", "shape": [S, S, 1], "names": ["height", "width", "channels"],
        "info": {"video.is_depth_map": True, "video.codec": "ffv1", "video.pix_fmt": "gray16le"},
    },
    "observation.state": {"dtype": "float32", "shape": [3], "names": None},
    "action": {"dtype": "float32", "shape": [4], "names": None},
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
}  # fmt: skip


def _write_v30(root, *, lengths=LENGTHS, nan=None, depth_size=S, drop_rows=None, cut_video=0):
    """v3.0: one data file, one mp4 per camera for all episodes, meta/episodes parquet."""
    (root / "meta").mkdir(parents=True)
    info = {
        "codebase_version": "v3.0", "robot_type": "test", "fps": FPS,
        "total_episodes": len(lengths), "total_frames": sum(lengths), "chunks_size": 1000,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": FEATURES,
    }  # fmt: skip
    (root / "meta" / "info.json").write_text(json.dumps(info))
    k, e = camera(S)
    depth_mm = np.round(floor_depth(*camera(depth_size), depth_size) * 1000).astype(np.uint16)
    rows = {
        c: []
        for c in (
            "observation.state",
            "action",
            "timestamp",
            "frame_index",
            "episode_index",
            "index",
        )
    }
    eps = {c: [] for c in ("episode_index", "length", "data/chunk_index", "data/file_index",
                           "dataset_from_index", "dataset_to_index")}  # fmt: skip
    for key in ("observation.images.front", "observation.images.front_depth"):
        for c in ("chunk_index", "file_index", "from_timestamp", "to_timestamp"):
            eps[f"videos/{key}/{c}"] = []
    colour, depth, t0, index = [], [], 0.0, 0
    for ep, length in enumerate(lengths):
        action, state = _arrays(ep, length, nan_at=nan[1] if nan and nan[0] == ep else None)
        order = np.arange(length)[::-1]  # rows stored out of order: frame_index sorts them
        for t in order:
            rows["observation.state"].append(state[t].tolist())
            rows["action"].append(action[t].tolist())
            rows["timestamp"].append(t / FPS)
            rows["frame_index"].append(int(t))
            rows["episode_index"].append(ep)
            rows["index"].append(index + int(t))
        colour.append(_frames(length, S, S, ep))
        depth.append(np.repeat(depth_mm[None], length, 0))
        eps["episode_index"].append(ep)
        eps["length"].append(length)
        eps["data/chunk_index"].append(0)
        eps["data/file_index"].append(0)
        eps["dataset_from_index"].append(index)
        eps["dataset_to_index"].append(index + length)
        for key in ("observation.images.front", "observation.images.front_depth"):
            eps[f"videos/{key}/chunk_index"].append(0)
            eps[f"videos/{key}/file_index"].append(0)
            eps[f"videos/{key}/from_timestamp"].append(t0)
            eps[f"videos/{key}/to_timestamp"].append(t0 + length / FPS)
        t0 += length / FPS
        index += length
    if drop_rows:
        for c in rows:
            rows[c] = rows[c][:-drop_rows]
    (root / "data" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(rows), root / "data" / "chunk-000" / "file-000.parquet")
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(eps), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    videos = root / "videos"
    colour = np.concatenate(colour)
    _write_video(
        videos / "observation.images.front" / "chunk-000" / "file-000.mp4",
        colour[: len(colour) - cut_video],
    )
    _write_video(
        videos / "observation.images.front_depth" / "chunk-000" / "file-000.mp4",
        np.concatenate(depth),
        depth=True,
    )
    cam_info = root / "cameras.json"
    cam_info.write_text(
        json.dumps(
            {"observation.images.front_depth": {"intrinsics": k.tolist(), "extrinsics": e.tolist()}}
        )
    )
    return root, cam_info


def _write_v21(root, *, h=48, w=64, lengths=(4, 6)):
    """v2.1: a parquet and an mp4 per episode, meta/episodes.jsonl; a 48 x 64 camera."""
    (root / "meta").mkdir(parents=True)
    features = {
        "observation.image": {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channel"]},
        "observation.state": {"dtype": "float32", "shape": [3], "names": None},
        "action": {"dtype": "float32", "shape": [4], "names": None},
    }  # fmt: skip
    info = {
        "codebase_version": "v2.1", "fps": FPS, "chunks_size": 1000,
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        "features": features,
    }  # fmt: skip
    (root / "meta" / "info.json").write_text(json.dumps(info))
    lines = []
    for ep, length in enumerate(lengths):
        action, state = _arrays(ep, length)
        table = pa.table(
            {
                "observation.state": state.tolist(),
                "action": action.tolist(),
                "timestamp": (np.arange(length) / FPS).tolist(),
                "frame_index": list(range(length)),
                "episode_index": [ep] * length,
            }
        )
        (root / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(table, root / "data" / "chunk-000" / f"episode_{ep:06d}.parquet")
        _write_video(
            root / "videos" / "chunk-000" / "observation.image" / f"episode_{ep:06d}.mp4",
            _frames(length, h, w, ep),
        )
        lines.append(json.dumps({"episode_index": ep, "tasks": ["push"], "length": length}))
    (root / "meta" / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return root


def _closest(frame: torch.Tensor, candidates: np.ndarray) -> int:
    d = [np.abs(frame.numpy().astype(float) - c.astype(float)).mean() for c in candidates]
    return int(np.argmin(d))


def test_v30_many_episodes_per_file_round_trip(tmp_path):
    src, cams = _write_v30(tmp_path / "lr3")
    dst = tmp_path / "out3"
    n = import_lerobot(
        src, dst, camera_info=cams, num_points=N, workspace=WORKSPACE, progress=False
    )
    assert n == len(LENGTHS)
    meta = read_metadata(dst)
    assert meta["info"]["source_format"] == "LeRobot v3.0"
    assert meta["info"]["mapping"] == {
        "observation.images.front": "rgb",
        "observation.images.front_depth": "depth",
        "observation.state": "proprio",
        "action": "action",
    }
    buffer = load_demonstrations(dst, horizon=2)
    all_frames = np.concatenate([_frames(L, S, S, ep) for ep, L in enumerate(LENGTHS)])
    start = 0
    for ep, length in enumerate(LENGTHS):
        got = buffer.episode(ep)
        assert got.batch_size == torch.Size([length])
        assert torch.equal(got[ACTION_KEY][:, 1], torch.arange(length, dtype=torch.float32))
        assert (got[ACTION_KEY][:, 0] == ep).all() and (got[PROPRIO_KEY] == 0.5 * ep).all()
        truth = _frames(length, S, S, ep).transpose(0, 3, 1, 2)
        err = np.abs(got[RGB_KEY].numpy().astype(float) - truth).mean()
        assert err < 3.0, err  # H.264 at crf 18
        for t in range(length):  # each row got its own frame of the shared mp4
            assert _closest(got[RGB_KEY][t], all_frames.transpose(0, 3, 1, 2)) == start + t
        pts = got[POINT_CLOUD_KEY]
        assert pts.shape == (length, N, 3) and pts[..., 2].abs().max() < 2e-3  # 1 mm depth units
        start += length


def test_v21_episode_files_non_square_camera_and_smoke_training(tmp_path):
    src = _write_v21(tmp_path / "lr2")
    dst = tmp_path / "out2"
    mapping = "observation.image=rgb,observation.state=proprio,action=action"
    out = subprocess.run(
        [sys.executable, "-m", "dipole_trl.data.import_lerobot", str(src), str(dst),
         "--map", mapping, "--image-size", str(S), "--no-progress"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    meta = read_metadata(dst)
    assert meta["info"]["source_format"] == "LeRobot v2.1" and meta["num_episodes"] == 2
    assert "RGB-only" in meta["info"]["point_cloud"]
    buffer = load_demonstrations(dst, horizon=2)
    for ep, length in enumerate((4, 6)):
        got = buffer.episode(ep)
        assert got[RGB_KEY].shape == (length, 3, S, S)
        truth = np.stack([square_resize(f, S)[0] for f in _frames(length, 48, 64, ep)])
        assert np.abs(got[RGB_KEY].numpy().astype(float) - truth).mean() < 3.0
    small = dict(image_size=S, num_points=N, down_dims=(16, 32, 64))
    with pytest.raises(ValueError, match="observation.point_cloud"):
        check_policy_inputs(make_policy("pc_dp3", action_dim=4, proprio_dim=3, **small), dst)
    smoke_train(dst, "rgb_resnet18", image_size=S, num_points=N, steps=2)


def test_v30_smoke_training_with_points(tmp_path):
    src, cams = _write_v30(tmp_path / "lr3", lengths=(9, 10))
    dst = tmp_path / "out3"
    import_lerobot(src, dst, camera_info=cams, num_points=N, workspace=WORKSPACE, progress=False)
    smoke_train(dst, "dipole", image_size=S, num_points=N, steps=2)


def test_default_and_parsed_mappings():
    assert default_mapping(FEATURES) == {
        "observation.images.front": "rgb",
        "observation.images.front_depth": "depth",
        "observation.state": "proprio",
        "action": "action",
    }
    assert parse_mapping("a.b=rgb, c=proprio,d=proprio") == {
        "a.b": "rgb",
        "c": "proprio",
        "d": "proprio",
    }
    with pytest.raises(ValueError, match="FEATURE=ROLE"):
        parse_mapping("observation.state")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(nan=(1, 3)), r"file-000.parquet: episode 1: 'action': not finite \(NaN or inf\) at step 3"),
        (dict(depth_size=16), r"episode 0: depth 'observation.images.front_depth' is 16x16, its image 'observation.images.front' is 32x32"),
        (dict(drop_rows=2), r"episode 2: 4 rows, meta/episodes says length 6"),
        (dict(cut_video=2), r"episode 2: video .*file-000.mp4 has no frame at 1.6000 s \(row 4; 2 of 6 rows"),
    ],
)  # fmt: skip
def test_bad_datasets_are_refused_by_name_and_leave_nothing(tmp_path, kwargs, message):
    src, cams = _write_v30(tmp_path / "bad", **kwargs)
    dst = tmp_path / "out"
    with pytest.raises(DatasetImportError, match=message):
        import_lerobot(src, dst, camera_info=cams, num_points=N, progress=False)
    assert not (dst / "metadata.json").exists()


def test_foreign_directories_missing_features_and_cameras(tmp_path):
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "data.csv").write_text("a,b\n")
    with pytest.raises(
        DatasetImportError, match=r"not a LeRobot dataset: meta/info.json is missing .*data.csv"
    ):
        import_lerobot(tmp_path / "plain", tmp_path / "a")
    src, cams = _write_v30(tmp_path / "lr3", lengths=(3,))
    info = json.loads((src / "meta" / "info.json").read_text())
    with pytest.raises(
        DatasetImportError, match=r"missing feature 'observation.images.wrist' \(mapped to rgb\)"
    ):
        import_lerobot(
            src, tmp_path / "b", mapping={"observation.images.wrist": "rgb", "action": "action"}
        )
    with pytest.raises(
        DatasetImportError,
        match=r"camera_info: no intrinsics / extrinsics for camera 'observation.images.front_depth'",
    ):
        import_lerobot(src, tmp_path / "c")
    broken = json.loads(cams.read_text())
    del broken["observation.images.front_depth"]["intrinsics"]
    with pytest.raises(DatasetImportError, match="has no 'intrinsics'"):
        import_lerobot(src, tmp_path / "d", camera_info=broken)
    info["codebase_version"] = "v1.6"
    (src / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(
        DatasetImportError, match=r"codebase_version 'v1.6', expected one of \('v2.1', 'v3.0'\)"
    ):
        import_lerobot(src, tmp_path / "e", camera_info=cams)
    for name in "abcde":
        assert not (tmp_path / name / "metadata.json").exists()


def test_interrupted_import_resumes_to_the_same_dataset(tmp_path, monkeypatch):
    from dipole_trl.data import DemonstrationWriter

    src, cams = _write_v30(tmp_path / "lr3")
    kw = dict(camera_info=cams, num_points=N, workspace=WORKSPACE, progress=False)
    import_lerobot(src, tmp_path / "full", **kw)
    real = DemonstrationWriter.add_episode

    def dies_at_second(self, episode, **k):
        if self.num_episodes == 1:
            raise KeyboardInterrupt
        return real(self, episode, **k)

    monkeypatch.setattr(DemonstrationWriter, "add_episode", dies_at_second)
    with pytest.raises(KeyboardInterrupt):
        import_lerobot(src, tmp_path / "part", **kw)
    monkeypatch.setattr(DemonstrationWriter, "add_episode", real)
    assert read_metadata(tmp_path / "part")["num_episodes"] == 1
    assert import_lerobot(src, tmp_path / "part", **kw) == len(LENGTHS)
    a = load_demonstrations(tmp_path / "full", horizon=2)
    b = load_demonstrations(tmp_path / "part", horizon=2)
    for i in range(len(LENGTHS)):
        assert (a.episode(i) == b.episode(i)).all()


def test_image_features_stored_as_png_in_the_parquet(tmp_path):
    """LeRobot's ``dtype: image`` features: PNG bytes in a struct column (lossless)."""
    import cv2

    root = tmp_path / "img"
    (root / "meta").mkdir(parents=True)
    features = {
        "observation.image": {"dtype": "image", "shape": [S, S, 3], "names": None},
        "observation.state": {"dtype": "float32", "shape": [3], "names": None},
        "action": {"dtype": "float32", "shape": [4], "names": None},
    }
    info = {
        "codebase_version": "v2.1", "fps": FPS, "chunks_size": 1000, "features": features,
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
    }  # fmt: skip
    (root / "meta" / "info.json").write_text(json.dumps(info))
    frames = _frames(5, S, S, 0)
    png = [{"bytes": cv2.imencode(".png", f[..., ::-1])[1].tobytes(), "path": None} for f in frames]
    action, state = _arrays(0, 5)
    (root / "data" / "chunk-000").mkdir(parents=True)
    table = pa.table({"observation.image": png, "observation.state": state.tolist(),
                      "action": action.tolist(), "frame_index": list(range(5))})  # fmt: skip
    pq.write_table(table, root / "data" / "chunk-000" / "episode_000000.parquet")
    (root / "meta" / "episodes.jsonl").write_text(json.dumps({"episode_index": 0, "length": 5}))
    import_lerobot(root, tmp_path / "out", progress=False)
    got = load_demonstrations(tmp_path / "out", horizon=2).episode(0)
    assert torch.equal(got[RGB_KEY], torch.from_numpy(frames).permute(0, 3, 1, 2))
