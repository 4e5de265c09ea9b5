"""PPO-Clip with Spinning Up's semantics: the rollout buffer with GAE-lambda, and the update.

Buffer: ``finish_path(env, last_val)`` closes a trajectory; ``last_val`` is 0 when the episode
terminated and V(s_T) when it was cut off (truncated by the env, or at the end of the epoch).
Advantages are GAE-lambda, normalised over the whole batch; value targets are rewards-to-go
bootstrapped with ``last_val``.

Update: separate Adam optimisers for policy and value; ``train_pi_iters`` policy steps that stop as
soon as the approximate KL ``mean(logp_old - logp)`` exceeds ``1.5 * target_kl`` (the step that
would follow is not taken), then ``train_v_iters`` value steps on the mean squared error.
Every step takes the whole batch unless ``PPOConfig.minibatch_size`` is set. The networks' passes
run in ``PPOConfig.precision`` (bf16 autocast by default where the CPU has it); the losses, the KL
and the optimisers work in float32.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import torch

from stack.policy.config import PPOConfig, Precision
from stack.policy.exceptions import PolicyError
from stack.policy.networks import ActorCritic, preprocess


def discount_cumsum(x: np.ndarray, discount: float) -> np.ndarray:
    """Discounted cumulative sums along a 1-D array: ``y[t] = sum_k discount**k * x[t + k]``, float64."""
    x = np.asarray(x, dtype=np.float64)
    y = np.empty_like(x)
    running = 0.0
    for t in range(len(x) - 1, -1, -1):
        running = x[t] + discount * running
        y[t] = running
    return y


@dataclass(frozen=True)
class Batch:
    """One epoch's data, flattened over envs and steps (N = steps per epoch).

    ``obs`` shares memory with the buffer: it is valid until the buffer's next ``store``.
    """

    obs: torch.Tensor
    """(N, 4, 84, 84) uint8 observations."""
    act: torch.Tensor
    """(N, act_dim) float32 unclipped sampled actions."""
    ret: torch.Tensor
    """(N,) float32 rewards-to-go, the value targets."""
    adv: torch.Tensor
    """(N,) float32 GAE-lambda advantages, normalised to mean 0 and standard deviation 1."""
    logp: torch.Tensor
    """(N,) float32 log-probabilities of ``act`` under the policy that collected them."""


class PPOBuffer:
    """Trajectories of ``num_envs`` envs stepped together, ``steps_per_env`` steps each."""

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        act_dim: int,
        steps_per_env: int,
        num_envs: int = 1,
        gamma: float = 0.99,
        lam: float = 0.97,
    ) -> None:
        n, t = num_envs, steps_per_env
        self.obs = np.zeros((n, t, *obs_shape), dtype=np.uint8)
        self.act = np.zeros((n, t, act_dim), dtype=np.float32)
        self.rew = np.zeros((n, t), dtype=np.float32)
        self.val = np.zeros((n, t), dtype=np.float32)
        self.logp = np.zeros((n, t), dtype=np.float32)
        self.adv = np.zeros((n, t), dtype=np.float32)
        self.ret = np.zeros((n, t), dtype=np.float32)
        self.gamma, self.lam = gamma, lam
        self.num_envs, self.size = n, t
        self.ptr = 0
        self.path_start = np.zeros(n, dtype=np.int64)

    def store(
        self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, val: np.ndarray, logp: np.ndarray
    ) -> None:
        """Append one step of every env: obs (n, 4, 84, 84) uint8, act (n, act_dim), rew, val, logp (n,)."""
        if self.ptr >= self.size:
            raise PolicyError(
                f"PPOBuffer is full ({self.size} steps per env); call get() before storing more"
            )
        t = self.ptr
        self.obs[:, t] = obs
        self.act[:, t] = act
        self.rew[:, t] = rew
        self.val[:, t] = val
        self.logp[:, t] = logp
        self.ptr += 1

    def finish_path(self, env: int, last_val: float = 0.0) -> None:
        """Close env ``env``'s current trajectory: GAE advantages and rewards-to-go.

        Args:
            env: index of the env whose trajectory ends at the last stored step.
            last_val: 0 if the episode terminated, else V(s_T) of the state after the last step.
        """
        path = slice(int(self.path_start[env]), self.ptr)
        rews = np.append(self.rew[env, path], last_val)
        vals = np.append(self.val[env, path], last_val)
        deltas = rews[:-1] + self.gamma * vals[1:] - vals[:-1]
        self.adv[env, path] = discount_cumsum(deltas, self.gamma * self.lam)
        self.ret[env, path] = discount_cumsum(rews, self.gamma)[:-1]
        self.path_start[env] = self.ptr

    def get(self) -> Batch:
        """The full batch with normalised advantages; empties the buffer for the next epoch."""
        if self.ptr != self.size or np.any(self.path_start != self.size):
            raise PolicyError(
                f"PPOBuffer.get() needs a full buffer with every path finished: {self.ptr}/{self.size} "
                f"steps stored, paths open from {self.path_start.tolist()}; call finish_path for each env"
            )
        self.ptr = 0
        self.path_start[:] = 0
        adv = self.adv.reshape(-1)
        # Spinning Up divides by the plain std; the epsilon only guards a batch of equal advantages.
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        n = self.num_envs * self.size
        return Batch(
            obs=torch.from_numpy(self.obs.reshape(n, *self.obs.shape[2:])),
            act=torch.from_numpy(self.act.reshape(n, -1)),
            ret=torch.from_numpy(self.ret.reshape(n).copy()),
            adv=torch.from_numpy(adv.astype(np.float32)),
            logp=torch.from_numpy(self.logp.reshape(n).copy()),
        )


@dataclass(frozen=True)
class UpdateStats:
    """What one update did (Spinning Up's logged quantities)."""

    loss_pi: float
    """Clipped-surrogate loss before the update."""
    loss_v: float
    """Value loss (mean squared error) before the update."""
    delta_loss_pi: float
    """Policy loss at the last evaluated iteration minus ``loss_pi``."""
    delta_loss_v: float
    """Value loss at the last evaluated iteration minus ``loss_v``."""
    kl: float
    """Approximate KL mean(logp_old - logp) at the last evaluated policy iteration."""
    entropy: float
    """Entropy of the Gaussian policy after the update [nats]."""
    clipfrac: float
    """Fraction of samples whose ratio lay outside [1 - clip, 1 + clip] at the last evaluated iteration."""
    pi_steps: int
    """Policy gradient steps taken."""
    v_steps: int
    """Value gradient steps taken."""
    stopped_early: bool
    """Whether the policy steps stopped on KL > 1.5 * target_kl."""


UPDATE_DTYPES = {"bfloat16": torch.bfloat16, "float32": torch.float32}
"""Name -> number format of an update, as checkpoints record it."""


def native_bf16() -> bool:
    """Whether this CPU runs bf16 natively (oneDNN's test); elsewhere bf16 is emulated and slower."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def update_dtype(precision: Precision) -> torch.dtype:
    """The number format that ``precision`` means on this machine."""
    if precision == "auto":
        return torch.bfloat16 if native_bf16() else torch.float32
    return UPDATE_DTYPES[precision]


def dtype_name(dtype: torch.dtype) -> str:
    """``"bfloat16"`` or ``"float32"``, the key of ``dtype`` in :data:`UPDATE_DTYPES`."""
    return str(dtype).removeprefix("torch.")


class PPO:
    """The update rule for one :class:`ActorCritic`, with its two Adam optimisers."""

    def __init__(self, ac: ActorCritic, cfg: PPOConfig) -> None:
        self.ac = ac
        self.cfg = cfg
        self.dtype = update_dtype(cfg.precision)
        """Number format of the networks' passes in :meth:`update` (float32 or bfloat16); a resumed
        run sets its checkpoint's."""
        self.pi_optimizer = torch.optim.Adam(ac.pi.parameters(), lr=cfg.pi_lr)
        self.v_optimizer = torch.optim.Adam(ac.v.parameters(), lr=cfg.vf_lr)

    def _autocast(self) -> contextlib.AbstractContextManager[None]:
        """The networks' forward passes in :attr:`dtype` (their backward passes follow)."""
        if self.dtype == torch.float32:
            return contextlib.nullcontext()
        return torch.autocast("cpu", dtype=self.dtype)

    def loss_pi(
        self, x: torch.Tensor, act: torch.Tensor, adv: torch.Tensor, logp_old: torch.Tensor
    ) -> tuple[torch.Tensor, float, float]:
        """Clipped surrogate loss of preprocessed observations ``x`` (batch, C, H, W).

        Returns:
            loss ``-mean(min(ratio * adv, clip(ratio, 1 - eps, 1 + eps) * adv))``, approximate KL
            ``mean(logp_old - logp)``, and the clipped fraction.
        """
        eps = self.cfg.clip_ratio
        with self._autocast():
            mu = self.ac.pi(x)
        logp = self.ac.pi.log_prob(mu.float(), act)
        ratio = torch.exp(logp - logp_old)
        clip_adv = torch.clamp(ratio, 1.0 - eps, 1.0 + eps) * adv
        loss = -torch.min(ratio * adv, clip_adv).mean()
        with torch.no_grad():
            kl = (logp_old - logp).mean().item()
            clipfrac = ((ratio > 1.0 + eps) | (ratio < 1.0 - eps)).float().mean().item()
        return loss, kl, clipfrac

    def loss_v(self, x: torch.Tensor, ret: torch.Tensor) -> torch.Tensor:
        """Mean squared error of the critic on preprocessed ``x`` against rewards-to-go ``ret`` (batch,)."""
        with self._autocast():
            v = self.ac.v(x)
        return (v.float() - ret).pow(2).mean()

    def update(self, batch: Batch, generator: torch.Generator | None = None) -> UpdateStats:
        """Policy steps (early stop on KL), then value steps, on one epoch's ``batch``.

        Args:
            batch: the epoch's data.
            generator: shuffles the minibatches (unused for full-batch steps).
        """
        x = preprocess(batch.obs, self.ac.obs_shape, self.dtype)
        n = x.shape[0]
        size = self.cfg.minibatch_size or n
        minibatches = self._minibatches(n, size, self.cfg.train_pi_iters, generator)
        limit = 1.5 * self.cfg.target_kl
        # With minibatches the logged losses are the whole batch's, before and after, as full-batch
        # steps log them: a minibatch's loss, or two minibatches' difference, says nothing of the update.
        whole_before = self._whole_batch_losses(x, batch) if size < n else None

        pi_losses: list[float] = []
        kl = clipfrac = 0.0
        pi_steps, stopped = 0, False
        for idx in minibatches:
            self.pi_optimizer.zero_grad()
            xb, act, adv, logp = _take(idx, x, batch.act, batch.adv, batch.logp)
            loss, kl, clipfrac = self.loss_pi(xb, act, adv, logp)
            pi_losses.append(loss.item())
            if kl > limit:
                stopped = True
                break
            loss.backward()
            self.pi_optimizer.step()
            pi_steps += 1
        if not pi_losses:
            with torch.no_grad():
                loss, kl, clipfrac = self.loss_pi(x, batch.act, batch.adv, batch.logp)
            pi_losses.append(loss.item())

        v_losses: list[float] = []
        v_steps = 0
        for idx in self._minibatches(n, size, self.cfg.train_v_iters, generator):
            self.v_optimizer.zero_grad()
            xb, ret = _take(idx, x, batch.ret)
            loss_v = self.loss_v(xb, ret)
            v_losses.append(loss_v.item())
            loss_v.backward()
            self.v_optimizer.step()
            v_steps += 1
        if not v_losses:
            with torch.no_grad():
                v_losses.append(self.loss_v(x, batch.ret).item())

        if whole_before is not None:
            after = self._whole_batch_losses(x, batch)
            pi_losses, v_losses = [whole_before[0], after[0]], [whole_before[1], after[1]]
        return UpdateStats(
            loss_pi=pi_losses[0],
            loss_v=v_losses[0],
            delta_loss_pi=pi_losses[-1] - pi_losses[0],
            delta_loss_v=v_losses[-1] - v_losses[0],
            kl=kl,
            entropy=self.ac.pi.entropy().item(),
            clipfrac=clipfrac,
            pi_steps=pi_steps,
            v_steps=v_steps,
            stopped_early=stopped,
        )

    @torch.no_grad()
    def _whole_batch_losses(self, x: torch.Tensor, batch: Batch) -> tuple[float, float]:
        """The policy and value losses on all of ``batch`` (preprocessed images ``x``)."""
        return self.loss_pi(x, batch.act, batch.adv, batch.logp)[0].item(), self.loss_v(x, batch.ret).item()

    @staticmethod
    def _minibatches(
        n: int, size: int, passes: int, generator: torch.Generator | None
    ) -> list[torch.Tensor | None]:
        """Index sets of the gradient steps: ``None`` (all samples) per pass, or shuffled minibatches."""
        if size >= n:
            return [None] * passes
        steps: list[torch.Tensor | None] = []
        for _ in range(passes):
            perm = torch.randperm(n, generator=generator)
            steps += list(perm.split(size))
        return steps


def _take(idx: torch.Tensor | None, x: torch.Tensor, *rest: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Rows ``idx`` of every tensor (all rows for ``None``); images stay channels-last."""
    if idx is None:
        return (x, *rest)
    return (x[idx].contiguous(memory_format=torch.channels_last), *(t[idx] for t in rest))
