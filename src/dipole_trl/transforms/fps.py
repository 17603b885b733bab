"""Farthest point sampling (FPS), two implementations and a coverage measure.

FPS picks ``num_samples`` points one at a time, each the point farthest from those
already picked (Eldar et al., 1997); DP3 and DIPOLE downsample their point clouds with
it (paper, Appendix A). Two backends compute it:

* ``"fpsample"``: the ``fpsample`` package (Rust, CPU only), bucket-based FPS on a
  KD-tree with line splits ("QuickFPS"). On this project's CPU it turns the ~26k
  cropped points of a 256 x 256 depth frame into 4,096 samples in ~10 ms on one core.
* ``"torch"``: a vectorized exact FPS in torch, batched over frames (one ``argmax`` per
  sample over ``[F, n]`` distances). On a CPU it is ~40x slower than ``fpsample``, but
  it runs on any device, so it is the choice for CUDA tensors.

``backend="auto"`` picks ``fpsample`` for CPU tensors and ``torch`` otherwise
(``docs/performance.md`` has the measured figures, ``bench/bench_data.py`` makes them).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch

try:  # optional at import time, a dependency of the package
    import fpsample as _fpsample
except ImportError:  # pragma: no cover - exercised only without the dependency
    _fpsample = None

__all__ = ["farthest_point_sampling", "fps_coverage", "FPSBackend"]

FPSBackend = Literal["auto", "fpsample", "torch"]

# Height of fpsample's KD-tree (bucket size 2**h). 6 was within 10% of the fastest of
# 4..7 for 16k-65k points -> 4,096 samples on this project's CPU (bench/bench_data.py).
_KDTREE_HEIGHT = 6


def _start_index(n: int, generator: torch.Generator | None) -> int:
    return int(torch.randint(n, (1,), generator=generator).item())


def _fps_torch(points: torch.Tensor, num_samples: int, start: int) -> torch.Tensor:
    """Exact FPS of one cloud ``[n, 3]`` -> indices ``[num_samples]`` (long)."""
    n = points.shape[0]
    idx = torch.empty(num_samples, dtype=torch.long, device=points.device)
    dist = torch.full((n,), float("inf"), dtype=points.dtype, device=points.device)
    last = torch.tensor(start, device=points.device)
    for i in range(num_samples):
        idx[i] = last
        d = (points - points[last]).square_().sum(-1)
        torch.minimum(dist, d, out=dist)
        last = dist.argmax()
    return idx


def _fps_torch_batched(
    points: torch.Tensor, mask: torch.Tensor, num_samples: int, start: torch.Tensor
) -> torch.Tensor:
    """Exact FPS of ``F`` padded clouds ``[F, n, 3]`` with validity ``mask [F, n]``.

    Invalid slots start at distance ``-1`` so that they are never the farthest point.
    Returns ``[F, num_samples]`` indices; every frame needs ``>= num_samples`` valid points.
    """
    f, n, _ = points.shape
    rows = torch.arange(f, device=points.device)
    idx = torch.empty(f, num_samples, dtype=torch.long, device=points.device)
    invalid = ~mask
    dist = torch.full((f, n), float("inf"), dtype=points.dtype, device=points.device)
    dist.masked_fill_(invalid, -1.0)
    d = torch.empty_like(dist)
    last = start.to(points.device)
    for i in range(num_samples):
        idx[:, i] = last
        torch.sum((points - points[rows, last].unsqueeze(1)).square_(), -1, out=d)
        d.masked_fill_(invalid, -1.0)
        torch.minimum(dist, d, out=dist)
        last = dist.argmax(-1)
    return idx


def farthest_point_sampling(
    points: torch.Tensor,
    num_samples: int,
    *,
    backend: FPSBackend = "auto",
    generator: torch.Generator | None = None,
    start_index: int | None = None,
) -> torch.Tensor:
    """Indices of ``num_samples`` farthest-point samples of one point cloud.

    Args:
        points: ``[n, 3]`` (or ``[n, D]``) float points, ``n >= num_samples``.
        num_samples: how many indices to return.

    Keyword Args:
        backend: ``"fpsample"`` (CPU), ``"torch"`` (any device) or ``"auto"`` (the
            faster one for the tensor's device: ``fpsample`` on CPU).
        generator: draws the first point (the only random choice of FPS); the same
            seed gives the same samples.
        start_index: the first point, instead of drawing it (the torch backend returns it
            first; fpsample's bucket FPS seeds its search with it but need not keep it).

    Returns:
        ``[num_samples]`` long tensor of distinct indices into ``points`` (on its device).
        The torch backend returns them in FPS order; ``fpsample`` in its own order.

    Examples:
        >>> import torch
        >>> pts = torch.rand(1000, 3, generator=torch.Generator().manual_seed(0))
        >>> idx = farthest_point_sampling(pts, 64, start_index=0)
        >>> idx.shape, idx.unique().numel()
        (torch.Size([64]), 64)
        >>> torch.equal(idx, farthest_point_sampling(pts, 64, start_index=0))  # deterministic
        True
    """
    if points.ndim != 2:
        raise ValueError(f"points: got shape {list(points.shape)}, expected [n, D]")
    n = points.shape[0]
    if not 0 < num_samples <= n:
        raise ValueError(f"num_samples: got {num_samples}, expected 1..{n} (the number of points)")
    start = _start_index(n, generator) if start_index is None else int(start_index)
    if backend == "auto":
        backend = "fpsample" if points.device.type == "cpu" and _fpsample is not None else "torch"
    if backend == "fpsample":
        if _fpsample is None:
            raise ImportError("backend='fpsample' needs the fpsample package: pip install fpsample")
        arr = np.ascontiguousarray(points.detach().to("cpu", torch.float32).numpy())
        if num_samples == n:
            # fpsample needs strictly fewer samples than points; order by exact FPS.
            return _fps_torch(points.detach().float(), num_samples, start)
        h = max(1, min(_KDTREE_HEIGHT, n.bit_length() - 1))  # fpsample needs 2**h <= n
        out = _fpsample.bucket_fps_kdline_sampling(arr, num_samples, h=h, start_idx=start)
        return torch.from_numpy(out.astype(np.int64)).to(points.device)
    if backend == "torch":
        return _fps_torch(points.detach(), num_samples, start)
    raise ValueError(f"backend: got {backend!r}, expected 'auto', 'fpsample' or 'torch'")


def fps_coverage(points: torch.Tensor, samples: torch.Tensor, *, chunk: int = 8192) -> float:
    """Largest distance from a point of ``points [n, 3]`` to its nearest sample ``[m, 3]``.

    The covering radius: what FPS minimises greedily (within 2x of the optimum). Lower
    is better; ``bench/bench_data.py`` compares backends by it.
    """
    worst = torch.zeros((), dtype=torch.float64)
    s = samples.double()
    for i in range(0, points.shape[0], chunk):
        d = torch.cdist(points[i : i + chunk].double(), s).min(-1).values.max()
        worst = torch.maximum(worst, d)
    return float(worst)
