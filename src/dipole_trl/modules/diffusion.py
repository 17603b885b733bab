"""Noise schedule, forward noising and DDPM / DDIM reverse processes.

Numerically the schedulers Diffusion Policy and DP3 use (``diffusers``'
``DDPMScheduler`` and ``DDIMScheduler`` with ``beta_schedule="squaredcos_cap_v2"``,
``clip_sample=True``, ``variance_type="fixed_small"``, ``prediction_type="epsilon"``;
DDIM with ``set_alpha_to_one=True``, ``steps_offset=0``, ``eta=0``), written as a small
module whose schedule lives in buffers so that it moves with the policy's device and
travels in its ``state_dict``. ``tests/test_diffusion.py`` checks every step against
``diffusers``.

The paper (Table S1) trains with 100 DDPM steps and also samples with the full
100-step DDPM reverse process; DDIM with any number of steps runs on the same weights.
Note: the table's beta range ``[1e-4, 2e-2]`` belongs to a linear schedule and is
unused by ``squaredcos_cap_v2``, whose betas follow from the cosine ``alpha_bar``
(as in ``diffusers``); ``beta_schedule="linear"`` uses it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import torch
from torch import nn

__all__ = ["NoiseScheduler", "cosine_betas"]

SamplerName = Literal["ddpm", "ddim"]


def cosine_betas(num_timesteps: int, max_beta: float = 0.999) -> torch.Tensor:
    """Betas of the ``squaredcos_cap_v2`` schedule (Nichol and Dhariwal, 2021), float64.

    ``alpha_bar(t) = cos(((t + 0.008) / 1.008) * pi / 2) ** 2`` and
    ``beta_i = min(1 - alpha_bar((i + 1) / n) / alpha_bar(i / n), max_beta)``.
    """

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [
        min(1 - alpha_bar((i + 1) / num_timesteps) / alpha_bar(i / num_timesteps), max_beta)
        for i in range(num_timesteps)
    ]
    return torch.tensor(betas, dtype=torch.float64)


class NoiseScheduler(nn.Module):
    """The DDPM noise schedule with DDPM and DDIM samplers.

    Args:
        num_train_timesteps: diffusion steps in training (100).

    Keyword Args:
        beta_schedule: ``"squaredcos_cap_v2"`` (paper) or ``"linear"``.
        beta_start: first beta of the linear schedule.
        beta_end: last beta of the linear schedule.
        clip_sample: clip the predicted clean sample to ``[-clip_sample_range, clip_sample_range]``.
        clip_sample_range: the clipping bound (1.0: actions are normalized to ``[-1, 1]``).

    Examples:
        >>> import torch
        >>> sched = NoiseScheduler(100)
        >>> x0 = torch.zeros(2, 8, 9)
        >>> sched.add_noise(x0, torch.randn_like(x0), torch.tensor([0, 99])).shape
        torch.Size([2, 8, 9])
        >>> sample = sched.sample(lambda x, t: torch.zeros_like(x), (1, 8, 9), sampler="ddim",
        ...                       num_inference_steps=10)
        >>> bool(sample.abs().max() <= 1.0)
        True
    """

    alphas_cumprod: torch.Tensor
    betas: torch.Tensor

    def __init__(
        self,
        num_train_timesteps: int = 100,
        *,
        beta_schedule: Literal["squaredcos_cap_v2", "linear"] = "squaredcos_cap_v2",
        beta_start: float = 1e-4,
        beta_end: float = 2e-2,
        clip_sample: bool = True,
        clip_sample_range: float = 1.0,
    ) -> None:
        super().__init__()
        if beta_schedule == "squaredcos_cap_v2":
            betas = cosine_betas(num_train_timesteps).to(torch.float32)
        elif beta_schedule == "linear":
            betas = torch.linspace(beta_start, beta_end, num_train_timesteps, dtype=torch.float32)
        else:
            raise ValueError(
                f"NoiseScheduler: beta_schedule must be 'squaredcos_cap_v2' or 'linear', got {beta_schedule!r}"
            )
        # Same arithmetic as diffusers (float32 betas, float32 cumprod) so that the
        # numbers agree to the last bit.
        self.register_buffer("betas", betas, persistent=False)
        self.register_buffer("alphas_cumprod", torch.cumprod(1.0 - betas, dim=0), persistent=False)
        self.num_train_timesteps = num_train_timesteps
        self.beta_schedule = beta_schedule
        self.clip_sample = clip_sample
        self.clip_sample_range = clip_sample_range

    def extra_repr(self) -> str:
        return (
            f"num_train_timesteps={self.num_train_timesteps}, beta_schedule={self.beta_schedule!r}, "
            f"clip_sample={self.clip_sample}"
        )

    # ----------------------------------------------------------------- training
    def add_noise(
        self, sample: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor
    ) -> torch.Tensor:
        """``sqrt(abar_t) * x0 + sqrt(1 - abar_t) * eps``; ``timesteps`` int ``[B]``, sample ``[B, ...]``."""
        abar = self.alphas_cumprod[timesteps].to(sample.dtype)
        abar = abar.reshape(*abar.shape, *([1] * (sample.ndim - abar.ndim)))
        return abar.sqrt() * sample + (1 - abar).sqrt() * noise

    def sample_timesteps(
        self, batch_size: int, device: torch.device, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Uniform training steps in ``[0, num_train_timesteps)``, int64 ``[batch_size]``."""
        return torch.randint(
            0, self.num_train_timesteps, (batch_size,), device=device, generator=generator
        )

    # ---------------------------------------------------------------- inference
    def timesteps(self, num_inference_steps: int) -> list[int]:
        """The descending steps visited by a sampler (``diffusers``' "leading" spacing)."""
        if not 1 <= num_inference_steps <= self.num_train_timesteps:
            raise ValueError(
                f"num_inference_steps must be in [1, {self.num_train_timesteps}], got {num_inference_steps}"
            )
        ratio = self.num_train_timesteps // num_inference_steps
        return [i * ratio for i in reversed(range(num_inference_steps))]

    def _abar(self, t: int) -> torch.Tensor:
        return (
            self.alphas_cumprod[t] if t >= 0 else torch.ones((), device=self.alphas_cumprod.device)
        )

    def _predict_x0(self, eps: torch.Tensor, t: int, sample: torch.Tensor) -> torch.Tensor:
        abar_t = self._abar(t)
        x0 = (sample - (1 - abar_t) ** 0.5 * eps) / abar_t**0.5
        if self.clip_sample:
            x0 = x0.clamp(-self.clip_sample_range, self.clip_sample_range)
        return x0

    def ddpm_step(
        self,
        eps: torch.Tensor,
        t: int,
        sample: torch.Tensor,
        prev_t: int | None = None,
        *,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """One DDPM reverse step ``x_t -> x_prev`` with the fixed-small posterior variance."""
        prev_t = t - 1 if prev_t is None else prev_t
        abar_t, abar_prev = self._abar(t), self._abar(prev_t)
        beta_t = 1 - abar_t / abar_prev
        x0 = self._predict_x0(eps, t, sample)
        coef_x0 = abar_prev**0.5 * beta_t / (1 - abar_t)
        coef_xt = (1 - beta_t) ** 0.5 * (1 - abar_prev) / (1 - abar_t)
        mean = coef_x0 * x0 + coef_xt * sample
        if t == 0:
            return mean
        variance = ((1 - abar_prev) / (1 - abar_t) * beta_t).clamp(min=1e-20)
        noise = torch.randn(
            sample.shape, generator=generator, device=sample.device, dtype=sample.dtype
        )
        return mean + variance**0.5 * noise

    def ddim_step(
        self, eps: torch.Tensor, t: int, sample: torch.Tensor, prev_t: int
    ) -> torch.Tensor:
        """One deterministic DDIM step (``eta = 0``) from ``t`` to ``prev_t`` (``-1``: the end)."""
        abar_prev = self._abar(prev_t)
        x0 = self._predict_x0(eps, t, sample)
        return abar_prev**0.5 * x0 + (1 - abar_prev) ** 0.5 * eps

    # ----------------------------------------------------- a sampler without host syncs
    def step_table(
        self, sampler: SamplerName, num_inference_steps: int | None = None
    ) -> tuple[list[int], torch.Tensor]:
        """The visited steps and every step's update coefficients, for a static sampler.

        One reverse step of either sampler is ``x_prev = c_x0 * x0 + c_xt * x_t + c_eps *
        eps + sigma * noise`` with ``x0 = clip((x_t - s_1 * eps) / s_0)``; this returns the
        coefficients computed as :meth:`ddpm_step` / :meth:`ddim_step` compute them, so that
        :meth:`table_step` needs no Python number, no branch and no host sync: a
        ``torch.compile`` d or CUDA-graphed loop calls the same graph at every step.

        Returns:
            ``(steps, table)``: the descending steps (Python ints, as :meth:`timesteps`) and
            float32 ``[S, 6]`` on the schedule's device, rows ``(s_0, s_1, c_x0, c_xt, c_eps,
            sigma)``; ``sigma`` is 0 where the sampler draws no noise (DDIM, DDPM's last step).
        """
        if sampler not in ("ddpm", "ddim"):
            raise ValueError(f"sampler must be 'ddpm' or 'ddim', got {sampler!r}")
        steps = self.timesteps(num_inference_steps or self.num_train_timesteps)
        ratio = self.num_train_timesteps // len(steps)
        zero = torch.zeros((), device=self.alphas_cumprod.device)
        rows = []
        for t in steps:
            abar_t, abar_prev = self._abar(t), self._abar(t - ratio)
            if sampler == "ddpm":
                beta_t = 1 - abar_t / abar_prev
                c_x0 = abar_prev**0.5 * beta_t / (1 - abar_t)
                c_xt = (1 - beta_t) ** 0.5 * (1 - abar_prev) / (1 - abar_t)
                variance = ((1 - abar_prev) / (1 - abar_t) * beta_t).clamp(min=1e-20)
                coefs = (c_x0, c_xt, zero, variance**0.5 if t > 0 else zero)
            else:
                coefs = (abar_prev**0.5, zero, (1 - abar_prev) ** 0.5, zero)
            rows.append(torch.stack([abar_t**0.5, (1 - abar_t) ** 0.5, *coefs]))
        return steps, torch.stack(rows).to(torch.float32)

    def table_step(
        self, eps: torch.Tensor, sample: torch.Tensor, noise: torch.Tensor, coef: torch.Tensor
    ) -> torch.Tensor:
        """One reverse step from a :meth:`step_table` row ``coef [6]``; ``noise`` as ``sample``
        (zeros where ``sigma`` is 0)."""
        s0, s1, c_x0, c_xt, c_eps, sigma = coef.to(sample.dtype).unbind()
        x0 = (sample - s1 * eps) / s0
        if self.clip_sample:
            x0 = x0.clamp(-self.clip_sample_range, self.clip_sample_range)
        return c_x0 * x0 + c_xt * sample + c_eps * eps + sigma * noise

    @torch.no_grad()
    def sample(
        self,
        denoise: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        shape: tuple[int, ...],
        *,
        sampler: SamplerName = "ddpm",
        num_inference_steps: int | None = None,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """Draws ``x_T ~ N(0, I)`` and runs the reverse process.

        Args:
            denoise: ``eps = denoise(x_t, t)`` with ``x_t`` of ``shape`` and ``t`` an int64
                scalar tensor.
            shape: the sample's shape, e.g. ``[B, T, Da]``.

        Keyword Args:
            sampler: ``"ddpm"`` (paper) or ``"ddim"``.
            num_inference_steps: defaults to ``num_train_timesteps``.
            generator: RNG for the initial noise and the DDPM noise.
            device: where to sample; defaults to the schedule's device.

        Returns:
            the denoised sample, in the normalized space (``[-1, 1]`` when clipped).
        """
        device = self.alphas_cumprod.device if device is None else torch.device(device)
        steps = self.timesteps(num_inference_steps or self.num_train_timesteps)
        x = torch.randn(shape, generator=generator, device=device, dtype=dtype)
        ratio = self.num_train_timesteps // len(steps)
        timesteps = torch.tensor(steps, device=device)  # one copy to the device, not one a step
        for i, t in enumerate(steps):
            eps = denoise(x, timesteps[i])
            if sampler == "ddpm":
                x = self.ddpm_step(eps, t, x, t - ratio, generator=generator)
            elif sampler == "ddim":
                x = self.ddim_step(eps, t, x, t - ratio)
            else:
                raise ValueError(f"sampler must be 'ddpm' or 'ddim', got {sampler!r}")
        return x
