"""The diffusion (epsilon-prediction) loss of DIPOLE as a TorchRL ``LossModule``."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from dipole_trl.keys import ACTION_KEY, ACTION_PAD_KEY, validate_entry
from dipole_trl.policy import DiffusionPolicy

__all__ = ["DiffusionLoss"]


class DiffusionLoss(LossModule):
    """L2 noise-prediction loss of a :class:`~dipole_trl.policy.DiffusionPolicy`.

    For a batch of observation histories and target chunks ``a_0`` (normalized to
    ``[-1, 1]`` by the policy), draws ``t ~ U{0, ..., K-1}`` and ``eps ~ N(0, I)``, noises
    ``a_t = sqrt(abar_t) a_0 + sqrt(1 - abar_t) eps`` and returns the mean of
    ``||eps - eps_theta(a_t, t | c)||^2`` over the entries that are not padding
    (paper Sec. 3.3, Algorithm 1). Modality dropout acts inside ``policy.encode`` while
    the policy is in training mode.

    Args:
        policy: the policy; only its public methods are called (``encode``,
            ``normalize_action``, ``predict_noise`` and its ``scheduler``).

    Keyword Args:
        mask_padding: exclude padded target steps (``action_is_pad``) from the mean.
            When the entry is absent every step counts.
        reduction: ``"mean"`` (default), ``"sum"`` or ``"none"`` (per element
            ``[*B, T, Da]``, padded entries zeroed).

    Returns a TensorDict with ``loss_diffusion`` (the term to minimize).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from dipole_trl import make_policy, DiffusionLoss, keys
        >>> policy = make_policy("pc_dp3", action_dim=2, proprio_dim=2, num_points=16,
        ...                      down_dims=(16, 32, 64))
        >>> batch = TensorDict({
        ...     keys.POINT_CLOUD_KEY: torch.randn(4, 3, 16, 3),
        ...     keys.PROPRIO_KEY: torch.randn(4, 3, 2),
        ...     keys.ACTION_KEY: torch.rand(4, 8, 2) * 2 - 1,
        ...     keys.ACTION_PAD_KEY: torch.zeros(4, 8, dtype=torch.bool)}, batch_size=[4])
        >>> loss = DiffusionLoss(policy)
        >>> loss(batch)["loss_diffusion"].shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss.

        Attributes:
            action: the target chunk ``[*B, T, Da]`` in data units.
            action_is_pad: bool ``[*B, T]``, True where the target is padding.
        """

        action: NestedKey = ACTION_KEY
        action_is_pad: NestedKey = ACTION_PAD_KEY

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        policy: DiffusionPolicy,
        *,
        mask_padding: bool = True,
        reduction: str = "mean",
    ) -> None:
        super().__init__()
        self.policy = policy
        self.mask_padding = mask_padding
        self.reduction = reduction

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        return [*self.policy.in_keys, self.tensor_keys.action, self.tensor_keys.action_is_pad]

    @property
    def out_keys(self) -> list[str]:
        return ["loss_diffusion"]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        policy = self.policy
        batch = tensordict.batch_size
        validate_entry(
            tensordict, self.tensor_keys.action, trailing=(policy.horizon, policy.action_dim)
        )
        cond = policy.encode(tensordict).reshape(-1, policy.global_cond_dim)
        # Under bf16 autocast the networks' outputs are bf16; targets and error stay fp32.
        dtype = torch.promote_types(cond.dtype, torch.float32)
        target = policy.normalize_action(tensordict.get(self.tensor_keys.action).to(dtype))
        target = target.reshape(-1, policy.horizon, policy.action_dim)
        noise = torch.randn_like(target)
        timesteps = policy.scheduler.sample_timesteps(target.shape[0], target.device)
        noisy = policy.scheduler.add_noise(target, noise, timesteps)
        error = (policy.predict_noise(noisy, timesteps, cond).to(dtype) - noise).pow(2)
        error = error.reshape(*batch, policy.horizon, policy.action_dim)

        mask = None
        if self.mask_padding and tensordict.get(self.tensor_keys.action_is_pad, None) is not None:
            validate_entry(
                tensordict,
                self.tensor_keys.action_is_pad,
                dtype=torch.bool,
                trailing=(policy.horizon,),
            )
            valid = ~tensordict.get(self.tensor_keys.action_is_pad)
            mask = valid.unsqueeze(-1).expand_as(error)
        if self.reduction == "none":
            loss = error if mask is None else torch.where(mask, error, torch.zeros_like(error))
            return TensorDict({"loss_diffusion": loss}, batch_size=batch)
        loss = self._reduce_loss(error, mask=mask, reduction=self.reduction)
        return TensorDict({"loss_diffusion": loss}, batch_size=[])
