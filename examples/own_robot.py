"""A robot's control loop around a checkpoint trained on your own data: sensors -> runner -> action.

Usage::

    python examples/own_robot.py runs/mine/checkpoint.pt
    python examples/own_robot.py runs/mine/checkpoint.pt --episode 3 --mode async

``Sensors.read()`` is where a robot's readings come in, one control tick at a time: a
dict with ``"rgb"`` (uint8 ``[H, W, 3]``), ``"depth"`` (``[H, W]`` metres) with the
camera's ``"intrinsics"`` ``[3, 3]`` and camera-to-world ``"extrinsics"`` ``[4, 4]``, and
``"proprio"`` ``[Dp]``; the action returned goes to the robot's controller. The runner
(:class:`dipole_trl.deploy.PolicyRunner`) builds the image, the point cloud (with the
training data's crop box and camera conventions, stored in the checkpoint), the
observation history and the chunk execution.

As shipped, the sensors replay a held-out episode of the checkpoint's own dataset (its
stored image and point cloud, which the runner takes in place of depth + cameras, and its
proprioception), and the actions are compared with the demonstrated ones: the last line
printed is one JSON object with the steps, the mean squared error against the
demonstration and the runner's latency. Replace ``Sensors`` with your robot's.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from dipole_trl.checkpoint import load_checkpoint
from dipole_trl.data import DemonstrationBuffer
from dipole_trl.deploy import PolicyRunner
from dipole_trl.keys import ACTION_KEY, POINT_CLOUD_KEY, PROPRIO_KEY, RGB_KEY


class Sensors:
    """Replays one episode of a dataset as a robot's readings (replace with your robot's)."""

    def __init__(self, dataset: str, episode: int) -> None:
        self.steps = DemonstrationBuffer(dataset, horizon=1, check_version=False).episode(episode)
        self.t = 0

    def __len__(self) -> int:
        return self.steps.batch_size[0]

    def read(self) -> dict[str, np.ndarray]:
        step = self.steps[self.t]
        self.t += 1
        obs = {"proprio": step[PROPRIO_KEY].numpy()}
        if RGB_KEY in step.keys(True):
            obs["rgb"] = step[RGB_KEY].numpy()
        if POINT_CLOUD_KEY in step.keys(True):
            obs["point_cloud"] = step[POINT_CLOUD_KEY].numpy()
        return obs

    def demonstrated(self) -> np.ndarray:
        return self.steps[ACTION_KEY].numpy()


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("checkpoint")
    parser.add_argument(
        "--episode", type=int, default=None, help="default: the run's first held-out episode"
    )
    parser.add_argument("--mode", default="plain", choices=["plain", "ensemble", "async"])
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)

    state = load_checkpoint(args.checkpoint)
    dataset = (state.get("extra") or {}).get("dataset")
    config = state.get("config") or {}
    if not dataset:
        raise SystemExit(f"{args.checkpoint}: records no dataset to replay; give Sensors yours")
    episode = args.episode
    if episode is None:  # one the policy never trained on, where the run held one out
        plan = (config.get("episode_plan") or {}).get("val") or [0]
        episode = int(plan[0])

    sensors = Sensors(dataset, episode)
    with PolicyRunner.from_checkpoint(args.checkpoint, mode=args.mode, device=args.device) as runner:
        actions = [runner.act(sensors.read()).numpy() for _ in range(len(sensors))]
        latency = runner.latency()
    error = float(np.mean((np.stack(actions) - sensors.demonstrated()) ** 2))
    report = {
        "checkpoint": args.checkpoint,
        "dataset": dataset,
        "episode": episode,
        "steps": len(actions),
        "finite": bool(np.isfinite(np.stack(actions)).all()),
        "action_mse": error,
        "latency_ms_mean": latency.get("mean_ms"),
    }
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
