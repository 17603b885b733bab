"""robomimic HDF5 import: files written by h5py here, in robomimic's layout."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

h5py = pytest.importorskip("h5py")
pytest.importorskip("cv2")

from _import_utils import WORKSPACE, camera, floor_depth, frames, smoke_train  # noqa: E402

from dipole_trl import make_policy  # noqa: E402
from dipole_trl.data import DemonstrationWriter, load_demonstrations, read_metadata  # noqa: E402
from dipole_trl.data.importers import (  # noqa: E402
    DatasetImportError,
    check_policy_inputs,
    import_robomimic,
)
from dipole_trl.data.importers.robomimic import main as robomimic_main  # noqa: E402
from dipole_trl.keys import (  # noqa: E402
    ACTION_KEY,
    EXTRINSICS_KEY,
    INTRINSICS_KEY,
    POINT_CLOUD_KEY,
    PROPRIO_KEY,
    RGB_KEY,
)

S = 32
N = 64
NUM_DEMOS = 11  # demo_10 must sort after demo_9
PROPRIO = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")


def _write(path, *, depth=True, num_demos=NUM_DEMOS, edit=None, sideview=False):
    """A robomimic file: images and depth upside down, per-demo camera_info, masks."""
    k, e = camera(S)
    k2, e2 = camera(S, tilt_deg=-25.0)  # a second fixed camera, looking the other way
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {}})
        total = 0
        for i in range(num_demos):
            length = 4 + i % 3
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = length
            actions = np.zeros((length, 7))
            actions[:, 0] = i  # the demo number, to check the order
            actions[:, 1] = np.arange(length)
            g.create_dataset("actions", data=actions)
            obs = g.create_group("obs")
            obs.create_dataset("agentview_image", data=frames(length, S, i)[:, ::-1])
            obs.create_dataset("robot0_eye_in_hand_image", data=frames(length, S, 100 + i))
            obs.create_dataset("robot0_eef_pos", data=np.full((length, 3), 0.1 * i))
            obs.create_dataset("robot0_eef_quat", data=np.tile([1.0, 0, 0, 0], (length, 1)))
            obs.create_dataset("robot0_gripper_qpos", data=np.full((length, 2), -0.02))
            obs.create_dataset("object", data=np.zeros((length, 10)))
            if depth:
                d = np.repeat(floor_depth(k, e, S)[None, ::-1, :, None], length, 0)
                obs.create_dataset("agentview_depth", data=d)
                cams = {"agentview": {"intrinsics": k.tolist(), "extrinsics": e.tolist()}}
                if sideview:
                    d2 = np.repeat(floor_depth(k2, e2, S)[None, ::-1, :, None], length, 0)
                    obs.create_dataset("sideview_image", data=frames(length, S, 50 + i)[:, ::-1])
                    obs.create_dataset("sideview_depth", data=d2)
                    cams["sideview"] = {"intrinsics": k2.tolist(), "extrinsics": e2.tolist()}
                g.attrs["camera_info"] = json.dumps(cams)
            total += length
        data.attrs["total"] = total
        mask = f.create_group("mask")
        mask.create_dataset(
            "train", data=np.array([f"demo_{i}" for i in range(1, num_demos)], dtype="S")
        )
        mask.create_dataset("valid", data=np.array([b"demo_0"]))
        if edit is not None:
            edit(f)
    return path


def test_import_round_trips_sorted_demos_points_on_the_floor(tmp_path):
    src = _write(tmp_path / "lift.hdf5")
    dst = tmp_path / "lift"
    n = import_robomimic(src, dst, num_points=N, workspace=WORKSPACE, progress=False)
    assert n == NUM_DEMOS
    meta = read_metadata(dst)
    info = meta["info"]
    assert info["source_format"] == "robomimic hdf5" and info["cameras"] == ["agentview"]
    assert info["splits"] == {"train": list(range(1, NUM_DEMOS)), "valid": [0]}
    assert info["env_name"] == "Lift"
    assert [ep["info"]["source_episode"] for ep in meta["episodes"]][-2:] == ["demo_9", "demo_10"]
    buffer = load_demonstrations(dst, horizon=2)
    k, e = camera(S)
    for i in (0, 9, 10):
        ep = buffer.episode(i)
        length = 4 + i % 3
        assert ep.batch_size == torch.Size([length])
        assert (ep[ACTION_KEY][:, 0] == i).all()
        assert torch.equal(ep[ACTION_KEY][:, 1], torch.arange(length, dtype=torch.float32))
        proprio = ep[PROPRIO_KEY]
        assert proprio.shape == (length, 9)
        assert torch.allclose(proprio[:, :3], torch.tensor(0.1 * i))
        assert torch.equal(proprio[:, 3:7], torch.tensor([[1.0, 0, 0, 0]]).expand(length, 4))
        # upright again: exactly the frames that were flipped into the file
        upright = torch.from_numpy(frames(length, S, i)).permute(0, 3, 1, 2)
        assert torch.equal(ep[RGB_KEY], upright)
        assert (ep[RGB_KEY][:, 0, : S // 4] == 255).all()
        pts = ep[POINT_CLOUD_KEY]
        assert pts.shape == (length, N, 3)
        assert pts[..., 2].abs().max() < 1e-3  # on the floor: flip and axes were right
        assert np.allclose(ep[INTRINSICS_KEY][0].numpy(), k, atol=1e-5)
        assert np.allclose(ep[EXTRINSICS_KEY][0].numpy(), e, atol=1e-6)


def test_two_cameras_fuse_into_one_cloud_on_the_floor(tmp_path):
    src = _write(tmp_path / "two.hdf5", num_demos=2, sideview=True)
    one, two = tmp_path / "one", tmp_path / "two"
    import_robomimic(src, one, num_points=256, workspace=WORKSPACE, progress=False)
    import_robomimic(
        src, two, cameras=["agentview", "sideview"], num_points=256, workspace=WORKSPACE,
        progress=False,
    )  # fmt: skip
    a = load_demonstrations(one, horizon=2).episode(0)
    b = load_demonstrations(two, horizon=2).episode(0)
    assert torch.equal(a[RGB_KEY], b[RGB_KEY])  # the first camera's image in both
    assert b[POINT_CLOUD_KEY][..., 2].abs().max() < 1e-3
    # the second camera sees floor the first does not: the fused cloud reaches further
    y_one, y_two = a[POINT_CLOUD_KEY][..., 1], b[POINT_CLOUD_KEY][..., 1]
    assert y_two.min() < y_one.min() - 0.1 or y_two.max() > y_one.max() + 0.1


def test_command_line_and_smoke_training(tmp_path, capsys):
    src = _write(tmp_path / "lift.hdf5", num_demos=3)
    dst = tmp_path / "lift"
    cmd = [
        sys.executable, "-m", "dipole_trl.data.import_robomimic", str(src), str(dst),
        "--proprio", ",".join(PROPRIO), "--num-points", str(N),
        "--workspace=" + ",".join(map(str, [*WORKSPACE[0], *WORKSPACE[1]])), "--no-progress",
    ]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert read_metadata(dst)["num_episodes"] == 3
    smoke_train(dst, "dipole", image_size=S, num_points=N)
    with pytest.raises(SystemExit) as stop:  # bad input: exit status 2 and the reason
        robomimic_main([str(src), str(tmp_path / "x"), "--cameras", "frontview"])
    assert stop.value.code == 2 and "frontview" in capsys.readouterr().err


def test_rgb_only_file_is_refused_by_point_cloud_models(tmp_path):
    src = _write(tmp_path / "rgb.hdf5", depth=False, num_demos=2)
    dst = tmp_path / "rgb"
    import_robomimic(src, dst, progress=False)
    meta = read_metadata(dst)
    assert "observation.point_cloud" not in meta["keys"]
    assert "RGB-only" in meta["info"]["point_cloud"]
    small = dict(image_size=S, num_points=N, down_dims=(16, 32, 64))
    with pytest.raises(ValueError, match=r"rgb: the policy reads \['observation.point_cloud'\]"):
        check_policy_inputs(make_policy("pc_dp3", action_dim=7, proprio_dim=9, **small), dst)
    with pytest.raises(ValueError, match="RGB-only"):
        check_policy_inputs(make_policy("dipole", action_dim=7, proprio_dim=9, **small), dst)
    check_policy_inputs(make_policy("rgb_resnet18", action_dim=7, proprio_dim=9, **small), dst)
    with pytest.raises(KeyError, match="point_cloud"):
        load_demonstrations(dst, horizon=8, obs_keys=[POINT_CLOUD_KEY])
    smoke_train(dst, "rgb_resnet18", image_size=S, num_points=N, steps=2)
    with pytest.raises(DatasetImportError, match="missing key .agentview_depth."):
        import_robomimic(
            _write(tmp_path / "rgb2.hdf5", depth=False, num_demos=1), tmp_path / "y", depth=True
        )


def _nan_action(f):
    f["data/demo_3/actions"][2, 4] = np.nan


def _short_obs(f):
    del f["data/demo_2/obs/robot0_eef_pos"]
    f["data/demo_2/obs"].create_dataset("robot0_eef_pos", data=np.zeros((3, 3)))


def _small_depth(f):
    del f["data/demo_1/obs/agentview_depth"]
    f["data/demo_1/obs"].create_dataset("agentview_depth", data=np.ones((5, 16, 16)))


def _no_intrinsics(f):
    info = json.loads(f["data/demo_4"].attrs["camera_info"])
    del info["agentview"]["intrinsics"]
    f["data/demo_4"].attrs["camera_info"] = json.dumps(info)


def _no_quat(f):
    del f["data/demo_5/obs/robot0_eef_quat"]


def _string_actions(f):
    shape = f["data/demo_2/actions"].shape
    del f["data/demo_2/actions"]
    f["data/demo_2"].create_dataset("actions", data=np.full(shape, b"0.1", dtype="S3"))


@pytest.mark.parametrize(
    "edit, message",
    [
        (_nan_action, r"data/demo_3/actions: not finite \(NaN or inf\) at step 2 of 4"),
        (_short_obs, r"data/demo_2/obs/robot0_eef_pos has 3 steps, actions has 6"),
        (_small_depth, r"data/demo_1/obs/agentview_depth is 16x16, obs/agentview_image is 32x32"),
        (
            _no_intrinsics,
            r"data/demo_4 attrs\['camera_info'\]: camera 'agentview' has no 'intrinsics'",
        ),
        (_no_quat, r"data/demo_5/obs: missing key 'robot0_eef_quat'"),
        (_string_actions, r"data/demo_2/actions: got dtype \|S3 .*expected numbers"),
    ],
)
def test_bad_files_are_refused_by_name_and_leave_nothing(tmp_path, edit, message):
    src = _write(tmp_path / "bad.hdf5", num_demos=6, edit=edit)
    dst = tmp_path / "out"
    with pytest.raises(DatasetImportError, match=message) as err:
        import_robomimic(src, dst, num_points=N, progress=False)
    assert str(src) in str(err.value)
    assert not (dst / "metadata.json").exists()


def test_foreign_files_and_missing_cameras(tmp_path):
    text = tmp_path / "notes.hdf5"
    text.write_text("not hdf5")
    with pytest.raises(DatasetImportError, match="not a robomimic file: not HDF5"):
        import_robomimic(text, tmp_path / "a")
    other = tmp_path / "other.hdf5"
    with h5py.File(other, "w") as f:
        f.create_dataset("images", data=np.zeros((2, 2)))
    with pytest.raises(DatasetImportError, match=r"no group 'data'; the file holds \['images'\]"):
        import_robomimic(other, tmp_path / "b")
    src = _write(tmp_path / "lift.hdf5", num_demos=2)
    with pytest.raises(
        DatasetImportError, match=r"camera\(s\) \['frontview'\] asked, the file has"
    ):
        import_robomimic(src, tmp_path / "c", cameras=["frontview"])
    with pytest.raises(DatasetImportError, match="no mask/expert"):
        import_robomimic(src, tmp_path / "d", filter_key="expert")
    with pytest.raises(FileNotFoundError):
        import_robomimic(tmp_path / "missing.hdf5", tmp_path / "e")


def test_interrupted_import_resumes_to_the_same_dataset(tmp_path, monkeypatch):
    src = _write(tmp_path / "lift.hdf5", num_demos=5)
    full = tmp_path / "full"
    import_robomimic(src, full, num_points=N, workspace=WORKSPACE, progress=False)
    part = tmp_path / "part"
    real = DemonstrationWriter.add_episode

    def dies_at_third(self, episode, **kw):
        if self.num_episodes == 2:
            raise KeyboardInterrupt  # the process is stopped mid-import
        return real(self, episode, **kw)

    monkeypatch.setattr(DemonstrationWriter, "add_episode", dies_at_third)
    with pytest.raises(KeyboardInterrupt):
        import_robomimic(src, part, num_points=N, workspace=WORKSPACE, progress=False)
    assert read_metadata(part)["num_episodes"] == 2
    monkeypatch.setattr(DemonstrationWriter, "add_episode", real)
    assert import_robomimic(src, part, num_points=N, workspace=WORKSPACE, progress=False) == 5
    a, b = load_demonstrations(full, horizon=2), load_demonstrations(part, horizon=2)
    for i in range(5):
        assert (a.episode(i) == b.episode(i)).all()
    # the same DST from another file is refused, not mixed
    other = _write(tmp_path / "other.hdf5", num_demos=2)
    with pytest.raises(ValueError, match="contradicts"):
        import_robomimic(other, part, num_points=N, progress=False)
