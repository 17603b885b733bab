"""Validation without a simulator: a policy's figures on held-out demonstrations.

The two offline figures Diffusion Policy logs, on windows of episodes the run never trains
on (:func:`~dipole_trl.data.layout.plan_episodes` holds them out):

* ``loss``: the denoising loss (epsilon MSE at random diffusion steps, padding masked), as
  in training, with the noise and the steps drawn from a fixed seed: every evaluation
  sees the same draws, so the curve moves with the weights only;
* ``action_mse``: the mean squared error, in the data's units, between the chunk the
  policy samples (its inference sampler, from a fixed seed) and the demonstrated actions
  of the window, over the steps that are not padding.

For the fused models (RGB and points) both are also computed with the RGB feature masked
and with the point-cloud feature masked (``loss_rgb_masked``, ``action_mse_point_cloud_masked``,
...): the held-out side of the paper's masking evaluation. The validation runs in eval
mode (no modality dropout) under :func:`torch.random.fork_rng`, so that it draws nothing
from the training's random stream: a run with validation trains the same weights as one
without.

Examples:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> from dipole_trl import make_policy
    >>> from dipole_trl.data import DemonstrationWriter, DemonstrationBuffer
    >>> from dipole_trl.keys import ACTION_KEY, POINT_CLOUD_KEY, PROPRIO_KEY
    >>> root = tempfile.mkdtemp()
    >>> with DemonstrationWriter(root) as w:
    ...     for L in (12, 10):
    ...         _ = w.add_episode(TensorDict({ACTION_KEY: torch.randn(L, 2),
    ...             PROPRIO_KEY: torch.randn(L, 3), POINT_CLOUD_KEY: torch.randn(L, 16, 3)}, [L]))
    >>> policy = make_policy("pc_dp3", action_dim=2, proprio_dim=3, image_size=32,
    ...                      num_points=16, down_dims=(16, 32), horizon=8, num_inference_steps=2)
    >>> policy.set_normalization(DemonstrationBuffer(root, horizon=8).normalizer_stats())
    >>> validation = OfflineValidation(root, policy.config, episodes=[1], windows=4)
    >>> figures = validation(policy)
    >>> sorted(figures), validation.num_windows, figures == validation(policy)
    (['action_mse', 'loss'], 4, True)
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from dipole_trl.atomic import write_json_atomic
from dipole_trl.data import DemonstrationBuffer
from dipole_trl.keys import ACTION_KEY, ACTION_PAD_KEY
from dipole_trl.objectives import DiffusionLoss

__all__ = ["OfflineValidation", "ValidationLog", "masked_modalities", "plot_validation"]


def masked_modalities(policy_cfg) -> tuple[str, ...]:
    """``("none",)``, and ``"rgb"``, ``"point_cloud"`` for a model reading both."""
    if policy_cfg.uses_rgb and policy_cfg.uses_points:
        return ("none", "rgb", "point_cloud")
    return ("none",)


def _suffix(masked: str) -> str:
    return "" if masked == "none" else f"_{masked}_masked"


class OfflineValidation:
    """Held-out denoising loss and sampled-chunk error of a policy (module docstring).

    Args:
        root: the dataset directory.
        policy_cfg: the :class:`~dipole_trl.configs.policy.PolicyConfig` trained (its window and
            observation keys choose what is read).
        episodes: the held-out episode ids.

    Keyword Args:
        windows: held-out windows used, evenly spaced over all windows of ``episodes``
            (all of them when there are fewer).
        batch_size: windows per forward pass.
        masked: the maskings evaluated (default :func:`masked_modalities`).
        seed: the fixed seed of the noise, the diffusion steps and the sampler.
        device: where the windows are kept and the policy runs.
        sample: also the sampled chunk's error (``action_mse``); ``False``: the denoising
            loss only (a sampled chunk costs the sampler's every step).

    Raises:
        ValueError: ``episodes`` is empty, or none of them gives a window.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        policy_cfg,
        episodes: Sequence[int],
        *,
        windows: int = 64,
        batch_size: int = 32,
        masked: Sequence[str] | None = None,
        seed: int = 0,
        device: str | torch.device = "cpu",
        sample: bool = True,
    ) -> None:
        if not episodes:
            raise ValueError("OfflineValidation: no held-out episode to validate on")
        self.episodes = list(episodes)
        # a seeded sampler: an unseeded one draws its seed from the global torch RNG, which
        # would shift the training stream of a resumed run (it builds this after restoring)
        buffer = DemonstrationBuffer.for_policy(
            root, policy_cfg, episodes=self.episodes, seed=int(seed)
        )
        total = len(buffer.sampler)
        if total == 0:
            raise ValueError(
                f"{root}: the held-out episodes {self.episodes} give no window of "
                f"{tuple(policy_cfg.window)} (n_obs_steps, horizon, n_action_steps)"
            )
        count = min(int(windows), total)
        rows = torch.linspace(0, total - 1, count).round().long().unique()
        index, pad = buffer.sampler.window(rows)
        batch = buffer.storage.get(index)
        batch.set(ACTION_PAD_KEY, pad)
        self.device = torch.device(device)
        self.batch = batch.to(self.device)
        self.num_windows = int(rows.numel())
        self.batch_size = int(batch_size)
        self.masked = tuple(masked_modalities(policy_cfg) if masked is None else masked)
        self.seed = int(seed)
        self.sample = bool(sample)

    @property
    def names(self) -> list[str]:
        """The figures :meth:`__call__` returns, in order."""
        figures = ("loss", "action_mse") if self.sample else ("loss",)
        return [f"{f}{_suffix(m)}" for m in self.masked for f in figures]

    @torch.no_grad()
    def __call__(self, policy) -> dict[str, float]:
        """The figures of ``policy`` (eval mode inside; its mode is restored after)."""
        was_training = policy.training
        policy.eval()
        devices = [self.device] if self.device.type == "cuda" else []
        loss_module = DiffusionLoss(policy)
        out: dict[str, float] = {}
        try:
            with torch.random.fork_rng(devices=devices):
                for masked in self.masked:
                    with policy.masked(masked):
                        out.update(self._figures(policy, loss_module, _suffix(masked)))
        finally:
            policy.train(was_training)
        return out

    def _figures(self, policy, loss_module, suffix: str) -> dict[str, float]:
        torch.manual_seed(self.seed)  # the loss's noise and diffusion steps
        generator = torch.Generator(device=self.device).manual_seed(self.seed)
        loss_sum = sq_sum = 0.0
        weight = valid = 0
        for start in range(0, self.num_windows, self.batch_size):
            chunk = self.batch[start : start + self.batch_size]
            n = chunk.batch_size[0]
            loss_sum += float(loss_module(chunk)["loss_diffusion"]) * n
            weight += n
            if not self.sample:
                continue
            cond = policy.encode(chunk).reshape(n, policy.global_cond_dim)
            pred = policy.unnormalize_action(policy.sample(cond, generator=generator))
            target = chunk.get(ACTION_KEY).to(pred.dtype)
            keep = (~chunk.get(ACTION_PAD_KEY)).unsqueeze(-1).expand_as(pred)
            sq_sum += float((pred - target).pow(2)[keep].sum())
            valid += int(keep.sum())
        figures = {f"loss{suffix}": loss_sum / max(weight, 1)}
        if self.sample:
            figures[f"action_mse{suffix}"] = sq_sum / max(valid, 1)
        return figures


def plot_validation(history: Sequence[Mapping[str, Any]], path: str | os.PathLike) -> str:
    """A PNG of the held-out figures against training steps: loss (left), action MSE
    (right), one line per masking. Uses matplotlib's Agg backend.

    Args:
        history: ``{"step": int, "loss": float, "action_mse": float, ...}`` entries.
        path: the PNG to write (parent folders are created; written atomically).

    Returns:
        ``str(path)``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    steps = [h["step"] for h in history]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), dpi=120)
    for ax, figure, label in (
        (axes[0], "loss", "held-out denoising loss"),
        (axes[1], "action_mse", "held-out action MSE (data units)"),
    ):
        for j, masked in enumerate(("none", "rgb", "point_cloud")):
            name = f"{figure}{_suffix(masked)}"
            if history and name in history[0]:
                values = [h[name] for h in history]
                ax.plot(steps, values, "o-", color=f"C{j}", label=f"{masked} masked" if masked != "none" else "full input")
        ax.set_xlabel("training step")
        ax.set_ylabel(label)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, format="png")
    plt.close(fig)
    os.replace(tmp, path)
    return str(path)


class ValidationLog:
    """Runs a validation at its steps during training, logs it and keeps its history.

    The history is also written (atomically) to ``path`` after every validation, so that a
    resumed run keeps the figures of the steps before its checkpoint: entries past the
    step it resumes from are dropped (they are computed again, identically).

    Args:
        validation: the :class:`OfflineValidation` (``None``: nothing held out; the log
            stays empty).
        path: the JSON file of the history (``validation.json`` in the run directory).

    Keyword Args:
        every: steps between validations (and always at ``total_steps``).
        total_steps: the run's last step.
        logger: a TorchRL logger; each figure is logged as ``val/<name>``.
        plan: the run's episode plan (``EpisodePlan.to_dict()``), stored beside the history.
    """

    def __init__(
        self,
        validation: OfflineValidation | None,
        path: str | os.PathLike,
        *,
        every: int,
        total_steps: int,
        logger=None,
        plan: Mapping[str, Any] | None = None,
    ) -> None:
        self.validation = validation
        self.path = Path(path)
        self.every = max(int(every), 1)
        self.total_steps = int(total_steps)
        self.logger = logger
        self.plan = dict(plan or {})
        self.history: list[dict[str, Any]] = []

    def resume(self, step: int) -> None:
        """Keeps the stored entries up to ``step`` (the checkpoint resumed from)."""
        if self.validation is None or not self.path.is_file():
            return
        stored = json.loads(self.path.read_text()).get("history", [])
        self.history = [h for h in stored if int(h["step"]) <= step]

    def due(self, step: int) -> bool:
        return self.validation is not None and (step % self.every == 0 or step == self.total_steps)

    def __call__(self, step: int, policy) -> dict[str, Any] | None:
        """Validates ``policy`` if ``step`` is due; returns the entry (``None`` otherwise)."""
        if not self.due(step) or any(h["step"] == step for h in self.history):
            return None
        entry = {"step": int(step), **self.validation(policy)}
        self.history.append(entry)
        if self.logger is not None:
            for name, value in entry.items():
                if name != "step":
                    self.logger.log_scalar(f"val/{name}", value, step)
        write_json_atomic(self.path, self.summary())
        return entry

    def summary(self) -> dict[str, Any] | None:
        """What ``results.json`` holds under ``"validation"`` (``None``: nothing held out)."""
        if self.validation is None:
            return None
        return {
            "episodes": self.validation.episodes,
            "windows": self.validation.num_windows,
            "masked": list(self.validation.masked),
            "seed": self.validation.seed,
            "plan": self.plan,
            "history": self.history,
            "final": self.history[-1] if self.history else None,
        }
