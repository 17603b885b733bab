"""PonderV2's rendering pretraining: rays, NeuS rendering, the pretraining run, the loader.

Real benchmark frames: two scripted ``close_box`` L1 demonstrations at 32 px / 64 points,
generated once per module by the library's own generator.
"""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

pytest.importorskip("spconv")

from dipole_trl import keys, make_policy  # noqa: E402
from dipole_trl.data import load_demonstrations, read_metadata  # noqa: E402
from dipole_trl.data.generate import generate  # noqa: E402
from dipole_trl.geometry import back_project  # noqa: E402
from dipole_trl.modules.baselines import pretrained_from  # noqa: E402
from dipole_trl.modules.ponder import PonderV2Renderer, sample_rays  # noqa: E402
from dipole_trl.pretrain import load_pretrained_encoder  # noqa: E402
from dipole_trl.pretrain.ponderv2 import _KEYS, pretrain_ponderv2  # noqa: E402

IMAGE, POINTS = 32, 64
SMOKE = dict(
    image_size=IMAGE,
    num_points=POINTS,
    n_obs_steps=2,
    horizon=8,
    n_action_steps=4,
    down_dims=(32, 64, 128),
    num_inference_steps=4,
    sampler="ddim",
    spunet_config="cpu",
)
SMALL_RENDERER = dict(resolution=8, eikonal_points=512)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("ponder") / "close_box_L1"
    generate("close_box", "L1", 2, root, image_size=IMAGE, num_points=POINTS, progress=False)
    return root


@pytest.fixture(scope="module")
def frames(demos):
    buffer = load_demonstrations(
        demos, horizon=1, obs_keys=_KEYS, batch_size=4, with_replacement=True, seed=0
    )
    bounds = torch.tensor(read_metadata(demos)["info"]["workspace"], dtype=torch.float32)
    return buffer.sample(), bounds


def _rays(frames, num_rays=64, seed=0):
    batch, bounds = frames
    return sample_rays(
        batch.get(keys.RGB_KEY)[:, 0],
        batch.get(keys.DEPTH_KEY)[:, 0],
        batch.get(keys.INTRINSICS_KEY)[:, 0],
        batch.get(keys.EXTRINSICS_KEY)[:, 0],
        bounds,
        num_rays,
        generator=torch.Generator().manual_seed(seed),
    )


def test_rays_end_on_the_back_projected_pixels(frames):
    batch, bounds = frames
    rays = _rays(frames)
    assert rays.valid.all()
    surface = rays.origin + rays.depth[..., None] * rays.direction  # [B, R, 3]
    pixels = back_project(
        batch.get(keys.DEPTH_KEY)[:, 0],
        batch.get(keys.INTRINSICS_KEY)[:, 0],
        batch.get(keys.EXTRINSICS_KEY)[:, 0],
    ).flatten(1, 2)  # [B, H*W, 3]
    gap = (surface[:, :, None] - pixels[:, None]).norm(dim=-1).amin(-1)
    assert float(gap.max()) < 1e-5  # every ray ends on a pixel's back-projected point
    assert bool(((surface >= bounds[0] - 1e-6) & (surface <= bounds[1] + 1e-6)).all())
    assert bool((rays.near < rays.depth).all() and (rays.depth < rays.far).all())
    # the colour is that pixel's
    assert float(rays.rgb.min()) >= 0.0 and float(rays.rgb.max()) <= 1.0


def test_a_plane_renders_at_its_true_depth(frames):
    _, bounds = frames
    rays = _rays(frames, num_rays=128)
    renderer = PonderV2Renderer(8, bounds, resolution=4, uniform_samples=256, surface_samples=0)
    height = 0.80  # a table-like plane inside the workspace (0.755 .. 1.2 m)
    with torch.no_grad():
        renderer.variance.fill_(0.8)  # a sharp surface (inv_s ~ 3,000 per metre)
        z = renderer.sample_depths(rays)
        out = renderer.render(
            torch.zeros(4, 32, 4, 4, 4), rays, z, sdf_fn=lambda p: p[..., 2] - height
        )
    true = (height - rays.origin[..., 2]) / rays.direction[..., 2]
    hit = (true > rays.near + 0.01) & (true < rays.far - 0.01)  # 1 cm inside the box
    miss = true > rays.far + 0.01  # the plane lies beyond the box's exit
    assert hit.float().mean() > 0.5
    error = (out["depth"] - true).abs()[hit]
    assert float(error.mean()) < 0.002, f"mean depth error {float(error.mean()) * 1000:.1f} mm"
    assert float(out["opacity"][hit].min()) > 0.99
    # rays that leave the box before reaching the plane stay transparent
    if miss.any():
        assert float(out["opacity"][miss].max()) < 0.05


def test_pretraining_learns_depth_and_the_checkpoint_loads(demos, frames, tmp_path):
    ckpt = tmp_path / "pv2" / "encoder.pt"
    summary = pretrain_ponderv2(
        demos,
        out=ckpt,
        steps=40,
        batch_size=4,
        rays=128,
        lr=3e-3,
        config="cpu",
        renderer_kwargs=SMALL_RENDERER,
        log_every=0,
    )
    errors = summary["depth_errors"]
    first, last = sum(errors[:5]) / 5, sum(errors[-5:]) / 5
    assert last < 0.7 * first, f"rendered depth error {first:.3f} -> {last:.3f} m"
    assert ckpt.is_file() and not list(ckpt.parent.glob("*.tmp"))
    assert (
        summary["task"] == "close_box"
        and summary["bounds"] == read_metadata(demos)["info"]["workspace"]
    )

    batch, _ = frames
    policy = make_policy("pc_ponderv2", action_dim=9, proprio_dim=9, **SMOKE)
    encoder = policy.obs_encoder.point_encoder
    assert pretrained_from(policy) is None
    points = batch.get(keys.POINT_CLOUD_KEY)
    before = encoder(points)
    projection = {k: v.clone() for k, v in encoder.projection.state_dict().items()}
    reads = []
    load = torch.load
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(torch, "load", lambda *a, **k: reads.append(a[0]) or load(*a, **k))
        load_pretrained_encoder(policy, ckpt)  # the generic loader reads the format
    assert reads == [ckpt], reads  # and the file once, not once more for the module
    assert encoder.pretrained_from == str(ckpt) and pretrained_from(policy) == str(ckpt)
    assert not torch.allclose(before, encoder(points))
    for k, v in encoder.projection.state_dict().items():  # the projection is not pretrained
        torch.testing.assert_close(v, projection[k])
    state = torch.load(ckpt, weights_only=True)
    torch.testing.assert_close(encoder.stem[0].weight, state["encoder"]["stem.0.weight"])
    # the label travels with the policy's weights
    rebuilt = make_policy("pc_ponderv2", action_dim=9, proprio_dim=9, **SMOKE)
    rebuilt.load_state_dict(policy.state_dict())
    assert rebuilt.obs_encoder.point_encoder.pretrained_from == str(ckpt)

    paper_size = {**SMOKE, "spunet_config": "ponderv2"}
    with pytest.raises(ValueError, match="channels"):
        load_pretrained_encoder(
            make_policy("pc_ponderv2", action_dim=9, proprio_dim=9, **paper_size), ckpt
        )
    with pytest.raises(ValueError, match="voxel_size"):
        load_pretrained_encoder(
            make_policy("pc_ponderv2", action_dim=9, proprio_dim=9, voxel_size=0.01, **SMOKE), ckpt
        )
    with pytest.raises(TypeError, match="SpUNet"):
        load_pretrained_encoder(
            make_policy(
                "pc_dp3",
                action_dim=9,
                proprio_dim=9,
                **{k: v for k, v in SMOKE.items() if k != "spunet_config"},
            ),
            ckpt,
        )
    bad = tmp_path / "bad.pt"
    torch.save({"format": "something else"}, bad)
    with pytest.raises(ValueError, match="format is 'something else'"):
        load_pretrained_encoder(policy, bad)


def test_workspace_is_required(demos, tmp_path, monkeypatch):
    import dipole_trl.pretrain.ponderv2 as ponderv2

    meta = read_metadata(demos)
    del meta["info"]["workspace"]
    monkeypatch.setattr(ponderv2, "read_metadata", lambda root: meta)
    with pytest.raises(ValueError, match="info.workspace"):
        pretrain_ponderv2(demos, out=tmp_path / "x.pt", steps=1, config="cpu")
    with pytest.raises(ValueError, match="config"):
        pretrain_ponderv2(demos, out=tmp_path / "x.pt", steps=1, config="huge")
    assert not (tmp_path / "x.pt").exists()


def test_pretrain_command(demos, tmp_path):
    out = tmp_path / "cli.pt"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dipole_trl.pretrain.ponderv2",
            str(demos),
            "--out",
            str(out),
            "--steps",
            "2",
            "--batch-size",
            "2",
            "--rays",
            "32",
            "--config",
            "cpu",
            "--resolution",
            "8",
            "--threads",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    state = torch.load(out, weights_only=True)
    assert state["format"] == "dipole_trl.ponderv2_encoder"
    assert state["encoder_config"]["config"] == "cpu"
    assert state["encoder_config"]["voxel_size"] == 0.005
    assert state["pretraining"]["steps"] == 2
