"""Typed configuration of PPO training: the networks, the update, the run; and the named presets.

``PRESETS["paper"]`` is the paper's schedule (Zhang & Zheng 2022, 4.3, built on Spinning Up's PPO):
50 epochs of 4000 steps, gamma 0.99, lambda 0.97, clip 0.2, target KL 0.01, both learning rates
1e-3, 80 full-batch policy and 80 full-batch value steps per epoch. Other presets are named and
leave it as it is.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from stack.policy.exceptions import InvalidConfig

RewardMode = Literal["hierarchical", "hierarchical_once", "sparse", "dense"]
"""Reward modes of the task environment (``stack/ArmGrasp-v0``'s ``reward_mode``)."""
ObsMode = Literal["rgbd", "gray4"]
"""Observation modes of the task environment (``obs_mode``): RGB + depth, or four stacked gray frames."""
Precision = Literal["auto", "bfloat16", "float32"]
"""Number format of the update's forward and backward passes (:attr:`PPOConfig.precision`)."""
RolloutMode = Literal["auto", "per_env", "lockstep"]
"""How several envs step through an epoch (:attr:`TrainConfig.rollout`)."""
PresetName = Literal["paper", "minibatch"]
"""Names of :data:`PRESETS`."""


@dataclass(frozen=True)
class NetworkConfig:
    """The CNN actor and critic: three conv layers, a pooling layer, a fully connected layer, Tanh.

    The default sizes were chosen by timing one full-batch gradient step (forward, backward, Adam)
    on 4000 images with 2 threads (``python bench/train.py``): about 0.2 s (0.15 s in bf16), against
    0.5 s for channels (16, 32, 32) with 8-4-3 kernels and 1.6 s for the Nature-DQN CNN (32, 64, 64;
    FC 512).
    The paper's 80 + 80 such steps per epoch decide the run time.
    """

    channels: tuple[int, int, int] = (8, 16, 16)
    """Output channels of the three convolutional layers."""
    kernels: tuple[int, int, int] = (4, 3, 3)
    """Square kernel sizes of the three convolutional layers [px]."""
    strides: tuple[int, int, int] = (4, 2, 1)
    """Strides of the three convolutional layers [px]; 84 -> 21 -> 10 -> 8 with the defaults."""
    pool: int = 2
    """Kernel and stride of the max-pooling layer after the last convolution [px]."""
    hidden: int = 64
    """Width of the fully connected layer between the pooled features and the output."""
    shared_trunk: bool = False
    """Share the convolutional trunk and fully connected layer between actor and critic (the paper
    uses two separate networks). Both optimisers then update the shared layers."""
    log_std_init: float = -0.5
    """Initial value of the state-independent log standard deviation of the Gaussian policy."""

    def __post_init__(self) -> None:
        for name in ("channels", "kernels", "strides"):
            values = getattr(self, name)
            if len(values) != 3 or any(int(v) < 1 for v in values):
                raise InvalidConfig(
                    f"NetworkConfig.{name} = {values!r}; it needs three positive integers, one per conv layer"
                )
        if self.pool < 1 or self.hidden < 1:
            raise InvalidConfig(
                f"NetworkConfig.pool = {self.pool}, hidden = {self.hidden}; both must be >= 1"
            )
        if not math.isfinite(self.log_std_init):
            raise InvalidConfig(
                f"NetworkConfig.log_std_init = {self.log_std_init!r}; give a finite log standard deviation "
                "(-0.5 by default)"
            )


@dataclass(frozen=True)
class PPOConfig:
    """PPO-Clip update with Spinning Up's semantics."""

    gamma: float = 0.99
    """Discount factor gamma."""
    lam: float = 0.97
    """GAE lambda."""
    clip_ratio: float = 0.2
    """Clip range epsilon of the probability ratio: ratio is clipped to [1 - eps, 1 + eps]."""
    target_kl: float = 0.01
    """Target approximate KL; policy steps stop early once mean(logp_old - logp) > 1.5 * target_kl."""
    pi_lr: float = 1e-3
    """Learning rate of the policy's Adam optimiser."""
    vf_lr: float = 1e-3
    """Learning rate of the value function's Adam optimiser."""
    train_pi_iters: int = 80
    """Policy iterations per epoch: gradient steps (full batch) or passes over the batch (minibatches)."""
    train_v_iters: int = 80
    """Value iterations per epoch: gradient steps (full batch) or passes over the batch (minibatches)."""
    minibatch_size: int | None = None
    """Samples per gradient step; ``None`` takes the whole epoch's batch in every step (the paper)."""
    precision: Precision = "auto"
    """Number format of the networks in the update's gradient steps: ``bfloat16`` runs them under
    autocast (weights, optimiser state, losses and the KL stay float32; 1.2-1.3 times faster per
    full-batch step on CPUs with native bf16, about 3 times slower on others, which emulate it),
    ``float32`` as it is, ``auto`` bfloat16 where oneDNN supports it natively and float32
    elsewhere; a run resumed with ``auto`` keeps the format its checkpoint records. Action sampling
    in the rollout is always float32."""

    def __post_init__(self) -> None:
        checks = {
            "gamma": 0.0 <= self.gamma <= 1.0,
            "lam": 0.0 <= self.lam <= 1.0,
            "clip_ratio": math.isfinite(self.clip_ratio) and self.clip_ratio > 0,
            "target_kl": math.isfinite(self.target_kl) and self.target_kl > 0,
            # An infinite rate makes every weight NaN in one step; Adam's steps are about the rate.
            "pi_lr": 0 < self.pi_lr <= 1,
            "vf_lr": 0 < self.vf_lr <= 1,
            "train_pi_iters": self.train_pi_iters >= 0,
            "train_v_iters": self.train_v_iters >= 0,
            "minibatch_size": self.minibatch_size is None or self.minibatch_size >= 1,
            "precision": self.precision in get_args(Precision),
        }
        bad = [f"{name} = {getattr(self, name)!r}" for name, ok in checks.items() if not ok]
        if bad:
            raise InvalidConfig(
                f"PPOConfig: {', '.join(bad)} out of range; gamma and lam lie in [0, 1], clip_ratio "
                "and target_kl are finite and > 0, the learning rates in (0, 1], the iteration counts >= 0, "
                "minibatch_size None or >= 1, precision one of auto, bfloat16, float32"
            )


@dataclass(frozen=True)
class TrainConfig:
    """One PPO training run: environment, schedule, update, networks, outputs."""

    preset: PresetName = "paper"
    """Named preset whose values are the defaults of every other option (see ``PRESETS``)."""
    env_id: str = "stack/ArmGrasp-v0"
    """Gymnasium id of the task; any env with Box(-1, 1, (3,)) actions and (4, 84, 84) uint8
    observations. ``module:Id`` imports ``module`` first (where the env registers itself)."""
    reward_mode: RewardMode = "hierarchical_once"
    """Reward mode passed to the env as ``reward_mode``. The default pays the paper's tiers once
    per episode: paid on every step (``hierarchical``) they teach hovering inside the 5 cm tier,
    and none of its runs has grasped more than 1 of 50 test episodes (``docs/results``)."""
    obs_mode: ObsMode = "rgbd"
    """Observation mode passed to the env as ``obs_mode``."""
    seed: int = 0
    """Seed of every random source: network init, action sampling, env resets."""
    epochs: int = 50
    """Epochs to train; each collects ``steps_per_epoch`` env steps, then updates once."""
    steps_per_epoch: int = 4000
    """Env steps per epoch, summed over the vector envs; the update's batch size."""
    curriculum_epochs: int = 0
    """A start-state curriculum (not the paper's): the share of training episodes that start with the
    gripper 6-14 cm above the object instead of at home falls linearly from all in epoch 1 to none
    from epoch K + 1 on, K being this value. From home the untrained policy enters the 5 cm tier,
    which a run must find to take off, in 1 % of the episodes; from near in 28 %
    (``bench/exploration.py``). 0: every episode from home (the paper)."""
    num_envs: int = 1
    """Environments stepped in parallel; when > 1, env 0 in the trainer's process and each other in a
    worker process (``stack.policy.vector.InlineVectorEnv``)."""
    rollout: RolloutMode = "auto"
    """How several envs step through an epoch. ``per_env``: each env collects all its steps at once in
    its own process with a copy of the policy, so that the grasp simulated inside one env's reaching
    step (some 50 control periods) does not hold up the others; ``lockstep``: all envs step together,
    one batched policy step per step. Both give the same numbers, bit for bit
    (``stack.policy.rollout``). ``auto``: ``per_env`` while there is a core per env (the case
    ``bench/rollout.py`` measures), else ``lockstep``."""
    out_dir: Path = Path("runs/ppo")
    """Folder of the run: checkpoint.pt, progress.csv, tb/ (TensorBoard), reward_curve.png."""
    resume: bool = False
    """Continue the run in ``out_dir`` from its checkpoint (same seed, same result as an unbroken run)."""
    init_from: Path | None = None
    """Warm start: the actor and critic start from this checkpoint's networks (its ``net`` settings must
    match); the optimisers, the epochs and the log start afresh. For a run that goes on from another
    with a different reward, e.g. ``hierarchical`` (which learns to approach) then ``hierarchical_once``
    (which pays for finishing)."""
    torch_threads: int = 2
    """Threads of torch's CPU kernels during the update (full-batch steps on thousands of images)."""
    rollout_threads: int = 1
    """Threads of torch while stepping the envs (a batch of ``num_envs`` images): one thread, since
    handing a tiny batch to a second thread costs more than it saves, on a busy machine many times more."""
    tensorboard: bool = True
    """Write TensorBoard event files under ``out_dir/tb``."""
    progress: bool = True
    """Show a progress bar with the epoch's return, success rate and steps/s."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """The PPO update."""
    net: NetworkConfig = field(default_factory=NetworkConfig)
    """The actor and critic networks."""

    def __post_init__(self) -> None:
        if self.preset not in get_args(PresetName):
            raise InvalidConfig(f"TrainConfig.preset = {self.preset!r}; known presets: {sorted(PRESETS)}")
        if self.curriculum_epochs < 0:
            raise InvalidConfig(
                f"TrainConfig.curriculum_epochs = {self.curriculum_epochs}; "
                "it must be >= 0 (0: no curriculum)"
            )
        counts = ("epochs", "steps_per_epoch", "num_envs", "torch_threads", "rollout_threads")
        if any(getattr(self, name) < 1 for name in counts):
            listed = ", ".join(f"{name} = {getattr(self, name)}" for name in counts)
            raise InvalidConfig(f"TrainConfig: {listed}; all must be >= 1")
        if self.steps_per_epoch % self.num_envs:
            raise InvalidConfig(
                f"TrainConfig.steps_per_epoch = {self.steps_per_epoch} is not a multiple of "
                f"num_envs = {self.num_envs}; every env takes the same number of steps per epoch"
            )
        if self.ppo.minibatch_size is not None and self.ppo.minibatch_size > self.steps_per_epoch:
            raise InvalidConfig(
                f"PPOConfig.minibatch_size = {self.ppo.minibatch_size} exceeds steps_per_epoch = "
                f"{self.steps_per_epoch}; lower it or pass --ppo.minibatch-size None for full-batch steps"
            )


PRESETS: dict[str, TrainConfig] = {
    "paper": TrainConfig(),
    "minibatch": TrainConfig(
        preset="minibatch",
        ppo=PPOConfig(train_pi_iters=10, train_v_iters=10, minibatch_size=500),
    ),
}
"""Named configurations. ``paper``: the paper's full-batch schedule. ``minibatch``: 10 passes of
shuffled minibatches of 500 samples for policy and value (8 gradient steps per pass), same
early stop on KL, checked on each minibatch."""


def get_preset(name: str) -> TrainConfig:
    """The preset called ``name``; raises :class:`InvalidConfig` listing the known names."""
    try:
        return PRESETS[name]
    except KeyError:
        raise InvalidConfig(f"unknown preset {name!r}; known presets: {sorted(PRESETS)}") from None


def config_to_dict(config: TrainConfig) -> dict[str, Any]:
    """``config`` as plain Python values (str, int, float, bool, None, lists, dicts) for a checkpoint."""
    data = dataclasses.asdict(config)
    data["out_dir"] = str(config.out_dir)
    data["init_from"] = None if config.init_from is None else str(config.init_from)
    return _lists(data)


def config_from_dict(data: dict[str, Any]) -> TrainConfig:
    """Inverse of :func:`config_to_dict`; raises :class:`InvalidConfig` on unknown or missing fields."""
    try:
        values = dict(data)
        # Runs stored before PPOConfig.precision existed updated in float32.
        values["ppo"] = PPOConfig(**{"precision": "float32", **values["ppo"]})
        net = dict(values["net"])
        for name in ("channels", "kernels", "strides"):
            net[name] = tuple(net[name])
        values["net"] = NetworkConfig(**net)
        values["out_dir"] = Path(values["out_dir"])
        init_from = values.get("init_from")
        values["init_from"] = None if init_from is None else Path(init_from)
        return TrainConfig(**values)
    except (KeyError, TypeError, ValueError) as error:  # ValueError: InvalidConfig among them
        raise InvalidConfig(f"stored training config does not fit TrainConfig: {error}") from error


def _lists(value: Any) -> Any:
    """Tuples to lists, recursively, so the dict holds only JSON-like values."""
    if isinstance(value, dict):
        return {key: _lists(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_lists(item) for item in value]
    return value
