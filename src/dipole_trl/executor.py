"""One episode executor: observation history plus action-chunk execution, for a batch of episodes.

:class:`EpisodeExecutor` is what runs between an environment and a chunking policy, in
simulation (:func:`dipole_trl.evaluation.evaluate`'s lockstep loop, ``B = K`` sub-envs)
and on a robot (:class:`dipole_trl.deploy.PolicyRunner`, ``B = 1``): the same code keeps
the history and decides which action each episode executes, so the two agree by
construction. Each call of :meth:`EpisodeExecutor.act` takes one observation per
episode and returns one action per episode::

    act(obs [B])  ─ history: the last To frames [B, To, ...] (after a reset: the first
                  │          frame repeated, Diffusion Policy's padding)
                  ├ policy(history) -> "action_pred" [B, T, Da] / "action_chunk" [B, Ta, Da]
                  │          (only when an episode needs a new chunk; one call, whole batch)
                  v
                  action [B, Da]

With ``To`` / ``T`` / ``Ta`` the policy's ``n_obs_steps`` / ``horizon`` /
``n_action_steps`` (the timing diagram of :mod:`dipole_trl.policy`), ``mode`` picks the
chunk transitions::

    "plain"     execute the Ta actions of a chunk ("action_chunk", or "action_pred"
                [To - 1 : To - 1 + Ta]), then denoise the next one from the history
    "ensemble"  ACT's temporal ensembling: denoise a chunk every step; the action for step
                t averages every chunk of the episode that covers t (each chunk's
                T - To + 1 actions from its current step on), chunk i (0 = oldest)
                weighted by exp(-decay * i)
    "async"     the next chunk is launched from the history when ``replan_margin``
                actions of the current one are left; it takes over when the current one
                runs out, skipping the steps that passed since launch (the first chunk of
                an episode is computed in the call). ``background=True`` denoises it in a
                thread (a robot); ``False`` at launch (a simulation: same numbers, no
                timing)

Episodes of a batch keep their own history and chunks; whenever one of them needs a
chunk, the policy is called once on the whole batch and only the rows that need one are
taken (the others' rows are dropped). A loop that resets finished episodes only where
:attr:`EpisodeExecutor.at_boundary` holds keeps every call useful to every episode.

Kept whole: one class whose history, chunk plan, pending async chunks and ensemble buffer
are one per-row state machine advanced by each ``act()`` and cut by each ``reset()``;
split over files, every transition would pass that state between them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from dipole_trl.keys import ACTION_CHUNK_KEY, ACTION_PRED_KEY, OBS_KEY

__all__ = ["CHUNK_MODES", "ChunkMode", "EpisodeExecutor", "default_replan_margin"]

ChunkMode = Literal["plain", "ensemble", "async"]
#: the chunk transitions of :class:`EpisodeExecutor`
CHUNK_MODES: tuple[str, ...] = ChunkMode.__args__


def default_replan_margin(n_obs_steps: int, horizon: int, n_action_steps: int) -> int:
    """The earliest async launch that still leaves a whole chunk of ``Ta`` actions after
    the switch: ``max(1, min(Ta - 1, T - To - Ta))``.

    Examples:
        >>> default_replan_margin(2, 16, 8)
        6
    """
    return max(1, min(n_action_steps - 1, horizon - n_obs_steps - n_action_steps))


def _done_future(value) -> Future:
    future: Future = Future()
    future.set_result(value)
    return future


class EpisodeExecutor:
    """Keeps the observation history of ``B`` episodes and executes a policy's action chunks.

    Args:
        policy: a TensorDict module reading ``in_keys`` (the ``history_keys`` as
            ``[B, To, ...]``, the others as given) and writing ``"action_chunk"``
            ``[B, Ta, Da]`` and / or ``"action_pred"`` ``[B, T, Da]`` (``"ensemble"`` and
            ``"async"`` need ``"action_pred"``).

    Keyword Args:
        n_obs_steps: ``To``, frames of history.
        n_action_steps: ``Ta``, actions executed per chunk.
        horizon: ``T``, actions predicted per chunk (needed by ``"ensemble"`` / ``"async"``).
        batch_size: ``B``, episodes stepped together.
        mode: ``"plain"``, ``"ensemble"`` or ``"async"`` (module docstring).
        in_keys: the entries of the policy's input (default ``policy.in_keys``).
        history_keys: those of ``in_keys`` stacked over ``To`` frames (default: those
            under ``"observation"``); the others are passed as last observed.
        chunk_key, pred_key: where the policy writes its chunks (default: its config's
            keys, else ``"action_chunk"`` / ``"action_pred"``).
        ensemble_decay: ``m`` of ACT's weights ``exp(-m * i)`` (``"ensemble"``; ACT: 0.01).
        replan_margin: ``"async"``: launch the next chunk when this many actions of the
            current one are left, ``1 .. min(Ta - 1, T - To - 1)`` (default
            :func:`default_replan_margin`).
        background: ``"async"``: denoise launched chunks in a background thread.
        refuse_non_finite: raise :class:`FloatingPointError` on a chunk with NaN / inf
            (a robot); ``False`` hands it on (a simulation, whose env ends such a step
            as a diverged failure).

    Attributes:
        inference_seconds: wall time of every policy call so far.
        stalls: ``"async"`` switches that waited for a chunk still being denoised.

    Examples:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> # a policy whose chunk repeats the latest proprio, 2 actions per chunk
        >>> policy = TensorDictModule(lambda p: p[:, -1:].expand(-1, 2, -1),
        ...                           in_keys=[("observation", "proprio")],
        ...                           out_keys=["action_chunk"])
        >>> executor = EpisodeExecutor(policy, n_obs_steps=2, n_action_steps=2, batch_size=1)
        >>> obs = lambda t: TensorDict({("observation", "proprio"): torch.tensor([[t]])}, [1])
        >>> [executor.act(obs(float(t))).item() for t in range(5)]
        [0.0, 0.0, 2.0, 2.0, 4.0]
        >>> executor.history[("observation", "proprio")][0, :, 0].tolist()
        [3.0, 4.0]
    """

    def __init__(
        self,
        policy,
        *,
        n_obs_steps: int,
        n_action_steps: int,
        horizon: int | None = None,
        batch_size: int = 1,
        mode: ChunkMode = "plain",
        in_keys: Sequence[NestedKey] | None = None,
        history_keys: Sequence[NestedKey] | None = None,
        chunk_key: NestedKey | None = None,
        pred_key: NestedKey | None = None,
        ensemble_decay: float = 0.01,
        replan_margin: int | None = None,
        background: bool = False,
        refuse_non_finite: bool = False,
    ) -> None:
        if mode not in CHUNK_MODES:
            raise ValueError(f"mode: got {mode!r}, expected one of {CHUNK_MODES}")
        if n_obs_steps < 1 or n_action_steps < 1 or batch_size < 1:
            raise ValueError(
                f"n_obs_steps / n_action_steps / batch_size: got {n_obs_steps} / "
                f"{n_action_steps} / {batch_size}, expected each >= 1"
            )
        to, ta = int(n_obs_steps), int(n_action_steps)
        if mode != "plain":
            if horizon is None:
                raise ValueError(f"mode={mode!r} needs the policy's horizon; got horizon=None")
            if horizon < to + ta - 1:
                raise ValueError(
                    f"horizon: got {horizon}, expected >= n_obs_steps {to} + n_action_steps "
                    f"{ta} - 1 (the executed actions must lie inside the prediction)"
                )
        self.policy = policy
        self.n_obs_steps, self.n_action_steps, self.batch_size = to, ta, int(batch_size)
        self.horizon = None if horizon is None else int(horizon)
        self.mode = mode
        config = getattr(policy, "config", None)
        self.chunk_key = chunk_key or getattr(config, "action_chunk_key", ACTION_CHUNK_KEY)
        self.pred_key = pred_key or getattr(config, "action_pred_key", ACTION_PRED_KEY)
        self.in_keys = list(policy.in_keys if in_keys is None else in_keys)
        if history_keys is None:
            history_keys = [k for k in self.in_keys if isinstance(k, tuple) and k[0] == OBS_KEY]
        self.history_keys = list(history_keys)
        self.ensemble_decay = float(ensemble_decay)
        self.replan_margin = None
        if mode == "async":
            margin = (
                default_replan_margin(to, self.horizon, ta)
                if replan_margin is None
                else int(replan_margin)
            )
            top = min(ta - 1, self.horizon - to - 1)
            if not 1 <= margin <= top:
                raise ValueError(
                    f"replan_margin: got {margin}, expected 1..{top} (at most "
                    f"n_action_steps {ta} - 1 actions are left once a chunk has started, and "
                    f"horizon {self.horizon} - n_obs_steps {to} - 1 keeps one action after "
                    "the switch)"
                )
            self.replan_margin = margin
        self.refuse_non_finite = bool(refuse_non_finite)
        self._pool = (
            ThreadPoolExecutor(1, thread_name_prefix="replan")
            if mode == "async" and background
            else None
        )
        self._lock = threading.Lock()
        self.inference_seconds: list[float] = []
        self.stalls = 0
        param = next(iter(policy.parameters()), None) if hasattr(policy, "parameters") else None
        self._policy_device = None if param is None else param.device
        self.history: dict[NestedKey, torch.Tensor] = {}  # key -> [B, To, ...]
        self._latest: dict[NestedKey, torch.Tensor] = {}  # passed-through keys, as last seen
        self._pending: list[tuple[Future, int, torch.Tensor]] = []  # (chunk, launch step, rows)
        self._plan: torch.Tensor | None = None  # [B, Ta, Da] (plain, async)
        self._chunks: list[tuple[int, torch.Tensor, torch.Tensor]] = []  # (step, [B, S, Da], rows)
        self._t = 0  # act() calls so far: the clock of the chunks
        self._fresh = torch.ones(self.batch_size, dtype=torch.bool)  # history to fill
        self._pos = torch.zeros(self.batch_size, dtype=torch.long)  # next action of the plan
        self._len = torch.zeros(self.batch_size, dtype=torch.long)  # actions in the plan

    # ------------------------------------------------------------------ episodes
    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Starts new episodes in the rows ``mask`` (bool ``[B]``; default all).

        Their next observation fills their history (the first frame repeated ``To``
        times); their chunks are dropped, so their next :meth:`act` denoises a chunk.
        """
        if mask is None:
            mask = torch.ones(self.batch_size, dtype=torch.bool)
        mask = torch.as_tensor(mask, dtype=torch.bool).reshape(-1).cpu()
        if mask.numel() != self.batch_size:
            raise ValueError(
                f"reset mask: got {mask.numel()} entries, expected batch_size {self.batch_size}"
            )
        self._fresh |= mask
        self._len[mask] = 0  # no action left: a new chunk at the next act()
        self._pos[mask] = 0
        kept = []
        for future, step, rows in self._pending:
            rows = rows & ~mask
            if rows.any():
                kept.append((future, step, rows))
            else:  # nobody waits for it: let it finish before anything else draws noise
                future.result()
        self._pending = kept
        self._chunks = [(s, c, v & ~mask) for s, c, v in self._chunks if (v & ~mask).any()]

    @property
    def at_boundary(self) -> bool:
        """Whether the next :meth:`act` starts a new chunk for some episode (always, for
        ``"ensemble"``): where a loop should reset the episodes that finished."""
        return self.mode == "ensemble" or bool((self._pos >= self._len).any())

    def close(self) -> None:
        """Waits for a launched chunk and stops the background thread (``"async"``)."""
        for future, _, _ in self._pending:
            future.result()
        self._pending = []
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    # ------------------------------------------------------------------ history
    def observe(self, observation: TensorDictBase) -> None:
        """Appends one observation per episode (``[B]``: each history key ``[B, ...]``)."""
        if tuple(observation.batch_size) != (self.batch_size,):
            raise ValueError(
                f"observation: got batch size {list(observation.batch_size)}, expected "
                f"[{self.batch_size}] (the executor's batch_size)"
            )
        fresh = self._fresh
        for key in self.in_keys:
            value = observation.get(key, default=None)
            if value is None:
                present = sorted(str(k) for k in observation.keys(True, True))
                raise KeyError(
                    f"the policy reads {key!r}: it is not in the observation, which holds {present}"
                )
            if key not in self.history_keys:
                self._latest[key] = value.clone()  # a launched chunk reads it later
                continue
            past = self.history.get(key)
            if past is not None and past.shape[2:] != value.shape[1:]:
                raise ValueError(
                    f"observation {key!r}: got a frame of shape {list(value.shape[1:])}, expected "
                    f"{list(past.shape[2:])} as before"
                )
            if past is None or fresh.all():
                stacked = value.unsqueeze(1).expand(-1, self.n_obs_steps, *value.shape[1:])
                self.history[key] = stacked.clone()
                continue
            stacked = torch.cat([past[:, 1:], value.unsqueeze(1)], dim=1)
            if fresh.any():
                rows = fresh.to(stacked.device)
                stacked[rows] = value[rows].unsqueeze(1).expand_as(stacked[rows])
            self.history[key] = stacked
        self._fresh = torch.zeros_like(fresh)

    def policy_input(self) -> TensorDict:
        """The policy's input now: the history ``[B, To, ...]`` and the passed-through keys,
        on the policy's device."""
        entries = {**self._latest, **self.history}
        td = TensorDict({k: entries[k] for k in self.in_keys}, batch_size=[self.batch_size])
        return td if self._policy_device is None else td.to(self._policy_device)

    # ------------------------------------------------------------------ policy calls
    def _infer(self, batch: TensorDict, device: torch.device) -> TensorDict:
        """The policy's chunks for ``batch`` (``"pred"`` [B, T, Da] and / or ``"chunk"``
        [B, Ta, Da]) on ``device``; timed."""
        start = time.perf_counter()
        out = self.policy(batch)
        chunks = {}
        for name, key in (("pred", self.pred_key), ("chunk", self.chunk_key)):
            value = out.get(key, default=None)
            if value is not None:
                chunks[name] = value.detach().to(device)
        if not chunks:
            raise KeyError(
                f"the policy wrote neither {self.chunk_key!r} nor {self.pred_key!r}; its output "
                f"holds {sorted(str(k) for k in out.keys(True, True))}"
            )
        if self.refuse_non_finite:
            for value in chunks.values():
                bad = ~torch.isfinite(value)
                if bad.any():  # never sent to a robot (NaN weights, a diverged run)
                    raise FloatingPointError(
                        f"the policy returned a non-finite action chunk ({int(bad.sum())} of "
                        f"{value.numel()} values NaN or inf, [B, T, Da] = {list(value.shape)}); "
                        "it is refused: check the checkpoint's weights"
                    )
        with self._lock:
            self.inference_seconds.append(time.perf_counter() - start)
        return TensorDict(chunks, batch_size=[self.batch_size])

    def _pred(self, out: TensorDict) -> torch.Tensor:
        pred = out.get("pred", default=None)
        if pred is None:
            raise KeyError(
                f"mode={self.mode!r} needs the whole predicted chunk {self.pred_key!r} "
                f"[B, T={self.horizon}, Da]; the policy wrote only {self.chunk_key!r}"
            )
        if pred.shape[:2] != (self.batch_size, self.horizon):
            raise ValueError(
                f"{self.pred_key!r}: got shape {list(pred.shape)}, expected "
                f"[B={self.batch_size}, T={self.horizon}, Da]"
            )
        return pred

    def _chunk(self, out: TensorDict) -> torch.Tensor:
        """The ``Ta`` actions to execute: ``"action_chunk"``, else the window of ``"action_pred"``."""
        chunk = out.get("chunk", default=None)
        if chunk is None:
            pred = out.get("pred")
            first = self.n_obs_steps - 1
            chunk = pred[:, first : first + self.n_action_steps]
        if chunk.shape[:2] != (self.batch_size, self.n_action_steps):
            raise ValueError(
                f"{self.chunk_key!r}: got shape {list(chunk.shape)}, expected "
                f"[K={self.batch_size}, Ta={self.n_action_steps}, Da]"
            )
        return chunk

    # ------------------------------------------------------------------ acting
    def act(self, observation: TensorDictBase) -> torch.Tensor:
        """Observes one frame per episode and returns the action each executes now, ``[B, Da]``.

        Raises:
            KeyError: the observation lacks a key the policy reads (named, with those it
                holds), or the policy wrote no chunk.
            ValueError: a chunk of another shape than ``[B, Ta, Da]`` / ``[B, T, Da]``.
            FloatingPointError: a non-finite chunk, with ``refuse_non_finite``.
        """
        self.observe(observation)
        device = observation.device
        if device is None:  # chunks are kept where the observations are
            device = next(iter({**self._latest, **self.history}.values())).device
        if self.mode == "ensemble":
            action = self._act_ensemble(device)
        else:
            action = self._act_chunked(device)
        self._t += 1
        return action

    def _store(self, rows: torch.Tensor, actions: torch.Tensor) -> None:
        """Starts new plans in ``rows`` from ``actions`` ``[B, L, Da]`` (``L <= Ta``)."""
        if self._plan is None or self._plan.shape[-1] != actions.shape[-1]:
            self._plan = actions.new_zeros(self.batch_size, self.n_action_steps, actions.shape[-1])
        n = actions.shape[1]
        self._plan[rows, :n] = actions[rows]
        self._pos[rows] = 0
        self._len[rows] = n

    def _act_chunked(self, device: torch.device) -> torch.Tensor:
        t = self._t
        need = self._pos >= self._len
        if self.mode == "async" and need.any():
            kept = []
            for future, step, rows in self._pending:  # launched chunks take over
                take = rows & need
                if take.any():
                    if not future.done():
                        self.stalls += 1
                    lo = self.n_obs_steps - 1 + (t - step)  # skip the steps since launch
                    pred = self._pred(future.result())
                    self._store(take, pred[:, lo : min(lo + self.n_action_steps, self.horizon)])
                    need &= ~take
                    rows = rows & ~take
                if rows.any():
                    kept.append((future, step, rows))
            self._pending = kept
        if need.any():  # plain: every chunk; async: an episode's first one
            out = self._infer(self.policy_input(), device)
            if self.mode == "async":
                self._pred(out)  # refused here, not at the first switch
            self._store(need, self._chunk(out))
        rows = torch.arange(self.batch_size)
        action = self._plan[rows, self._pos]
        self._pos += 1
        if self.mode == "async":
            waiting = torch.zeros(self.batch_size, dtype=torch.bool)
            for _, _, r in self._pending:
                waiting |= r
            launch = ~waiting & (self._len - self._pos <= self.replan_margin)
            if launch.any():
                batch = self.policy_input()  # the history now; the thread reads no shared state
                if self._pool is None:
                    future = _done_future(self._infer(batch, device))
                else:
                    future = self._pool.submit(self._infer, batch, device)
                self._pending.append((future, t, launch))
        return action

    def _act_ensemble(self, device: torch.device) -> torch.Tensor:
        t = self._t
        pred = self._pred(self._infer(self.policy_input(), device))
        chunk = pred[:, self.n_obs_steps - 1 :]  # steps t .. t + T - To
        self._chunks.append((t, chunk, torch.ones(self.batch_size, dtype=torch.bool)))
        self._chunks = [(s, c, v) for s, c, v in self._chunks if t - s < c.shape[1]]
        actions = torch.stack([c[:, t - s] for s, c, _ in self._chunks])  # [n, B, Da] oldest first
        valid = torch.stack([v for _, _, v in self._chunks]).to(actions.device)  # [n, B]
        # one episode at a time, over its own chunks only: the same numbers for any batch
        # size (torch's sums over dim 0 round differently with the shape reduced)
        out = []
        for b in range(self.batch_size):
            own = actions[valid[:, b], b]  # [n_b, Da], oldest first
            w = torch.exp(-self.ensemble_decay * torch.arange(len(own), dtype=torch.float32))
            w = w.to(own.device)
            out.append((w[:, None] * own).sum(0) / w.sum())
        return torch.stack(out)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(mode={self.mode!r}, batch_size={self.batch_size}, "
            f"n_obs_steps={self.n_obs_steps}, horizon={self.horizon}, "
            f"n_action_steps={self.n_action_steps})"
        )
