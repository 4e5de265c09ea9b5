"""The CNN actor and critic (paper 4.2): three conv layers, a pooling layer, a fully connected layer.

All hidden activations are Tanh; the input is the (4, 84, 84) uint8 observation, scaled to [0, 1]
inside :func:`preprocess`. The actor is a Gaussian policy: the network gives the mean of the 3-D
action and a state-independent parameter ``log_std`` gives its spread (Spinning Up's
``MLPGaussianActor``). The critic gives a scalar value. Two separate networks by default; with
``NetworkConfig.shared_trunk`` both heads sit on one trunk.

Images are fed channels-last: oneDNN's convolutions are about 3 times faster in that layout here
(the input's layout decides; the weights may stay as they are).
"""

from __future__ import annotations

import math
from typing import TypeVar

import torch
from torch import nn

from stack.policy.config import NetworkConfig
from stack.policy.exceptions import InvalidConfig, InvalidObservation

OBS_SHAPE: tuple[int, int, int] = (4, 84, 84)
"""Observation shape (channels, height, width) of the task, uint8."""
ACT_DIM = 3
"""Action size: the Cartesian move (dx, dy, dz) of the end effector, in [-1, 1] each."""

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_Layer = TypeVar("_Layer", nn.Conv2d, nn.Linear)


def layer_init(layer: _Layer, gain: float, generator: torch.Generator) -> _Layer:
    """Orthogonal weights scaled by ``gain`` and zero biases (CleanRL's ``layer_init``); returns ``layer``."""
    nn.init.orthogonal_(layer.weight, gain=gain, generator=generator)
    if layer.bias is not None:
        nn.init.zeros_(layer.bias)
    return layer


def preprocess(
    obs: torch.Tensor, obs_shape: tuple[int, ...] = OBS_SHAPE, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Observations ready for the trunk.

    Args:
        obs: (batch, 4, 84, 84) uint8 images.
        obs_shape: expected (channels, height, width).
        dtype: float32, or bfloat16 for an update under bf16 autocast (half the memory traffic).

    Returns:
        (batch, 4, 84, 84) ``dtype`` in [0, 1], channels-last memory format.
    """
    if obs.dtype != torch.uint8 or obs.dim() != 1 + len(obs_shape) or tuple(obs.shape[1:]) != obs_shape:
        raise InvalidObservation(
            f"observation batch has shape {tuple(obs.shape)} and dtype {obs.dtype}; expected "
            f"(batch, {', '.join(map(str, obs_shape))}) uint8 (channels first, values 0..255)"
        )
    return obs.contiguous(memory_format=torch.channels_last).to(dtype).div_(255.0)


class CNNTrunk(nn.Module):
    """conv-Tanh x3 -> max-pool -> flatten -> FC-Tanh.

    Input (batch, C, H, W) float32 in [0, 1]; output (batch, ``cfg.hidden``) features in (-1, 1).
    """

    def __init__(self, obs_shape: tuple[int, ...], cfg: NetworkConfig, generator: torch.Generator) -> None:
        super().__init__()
        gain = nn.init.calculate_gain("tanh")
        layers: list[nn.Module] = []
        in_channels = obs_shape[0]
        for out_channels, kernel, stride in zip(cfg.channels, cfg.kernels, cfg.strides, strict=True):
            layers += [layer_init(nn.Conv2d(in_channels, out_channels, kernel, stride), gain, generator)]
            layers += [nn.Tanh()]
            in_channels = out_channels
        layers += [nn.MaxPool2d(cfg.pool), nn.Flatten()]
        self.conv = nn.Sequential(*layers)
        with torch.no_grad():
            try:
                flat = self.conv(torch.zeros(1, *obs_shape)).shape[1]
            except RuntimeError as error:  # a kernel, stride or pool larger than what reaches it
                raise InvalidConfig(
                    f"NetworkConfig kernels {cfg.kernels}, strides {cfg.strides} and pool {cfg.pool} "
                    f"leave nothing of a {'x'.join(map(str, obs_shape[1:]))} image "
                    f"({str(error).splitlines()[0][:160]}); use smaller kernels, strides or pool"
                ) from None
        self.fc = nn.Sequential(layer_init(nn.Linear(flat, cfg.hidden), gain, generator), nn.Tanh())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.conv(x))


class Actor(nn.Module):
    """Gaussian policy: mean from the trunk, state-independent log standard deviation."""

    def __init__(
        self, trunk: CNNTrunk, hidden: int, act_dim: int, log_std_init: float, generator: torch.Generator
    ):
        super().__init__()
        self.trunk = trunk
        # A small last layer starts every action near zero, whatever the image.
        self.mu = layer_init(nn.Linear(hidden, act_dim), 0.01, generator)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Mean action (batch, act_dim) of preprocessed observations ``x`` (batch, C, H, W)."""
        return self.mu(self.trunk(x))

    def log_prob(self, mu: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Log-density log pi(act | obs) (batch,), summed over action dims.

        Args:
            mu: (batch, act_dim) means.
            act: (batch, act_dim) actions.
        """
        z = (act - mu) * torch.exp(-self.log_std)
        return (-0.5 * z.pow(2) - self.log_std - _HALF_LOG_2PI).sum(-1)

    def entropy(self) -> torch.Tensor:
        """Entropy of the Gaussian [nats], a scalar; the same for every observation."""
        return (0.5 + _HALF_LOG_2PI + self.log_std).sum()


class Critic(nn.Module):
    """State value V(obs)."""

    def __init__(self, trunk: CNNTrunk, hidden: int, generator: torch.Generator) -> None:
        super().__init__()
        self.trunk = trunk
        self.v = layer_init(nn.Linear(hidden, 1), 1.0, generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Values (batch,) of preprocessed observations ``x`` (batch, C, H, W)."""
        return self.v(self.trunk(x)).squeeze(-1)


class ActorCritic(nn.Module):
    """The actor ``pi`` and the critic ``v``; separate trunks unless ``cfg.shared_trunk``.

    ``pi.parameters()`` and ``v.parameters()`` are what the two optimisers update; with a shared
    trunk both lists hold the trunk.
    """

    def __init__(
        self,
        obs_shape: tuple[int, ...] = OBS_SHAPE,
        act_dim: int = ACT_DIM,
        cfg: NetworkConfig | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__()
        cfg = cfg or NetworkConfig()
        self.obs_shape = tuple(obs_shape)
        self.act_dim = act_dim
        self.cfg = cfg
        generator = torch.Generator().manual_seed(seed)
        pi_trunk = CNNTrunk(self.obs_shape, cfg, generator)
        v_trunk = pi_trunk if cfg.shared_trunk else CNNTrunk(self.obs_shape, cfg, generator)
        self.pi = Actor(pi_trunk, cfg.hidden, act_dim, cfg.log_std_init, generator)
        self.v = Critic(v_trunk, cfg.hidden, generator)

    @torch.no_grad()
    def step(
        self, obs: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample actions for a batch of observations.

        Args:
            obs: (batch, 4, 84, 84) uint8.
            generator: source of the Gaussian noise.

        Returns:
            action (batch, act_dim), unclipped sample; value (batch,); log-probability (batch,).
        """
        x = preprocess(obs, self.obs_shape)
        features = self.pi.trunk(x)
        mu = self.pi.mu(features)
        v_features = features if self.cfg.shared_trunk else self.v.trunk(x)
        value = self.v.v(v_features).squeeze(-1)
        action, logp = self._sample(mu, generator)
        return action, value, logp

    @torch.no_grad()
    def step_row(
        self, obs: torch.Tensor, generator: torch.Generator, row: int, rows: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Row ``row`` of :meth:`step` on a batch of ``rows`` observations, for one observation.

        Bit for bit what the batched step gives ``obs`` (4, 84, 84) uint8 at that row, whatever the
        other rows hold, and it draws the same noise. The convolutions run on ``obs`` alone (their
        results do not depend on the batch); the fully connected layers, whose kernels do, on
        ``rows`` copies of its features (tests/test_policy_rollout.py).

        Returns:
            action (act_dim,), value (), log-probability ().
        """
        x = preprocess(obs[None], self.obs_shape)
        features = self.pi.trunk.fc(self.pi.trunk.conv(x).repeat(rows, 1))
        mu = self.pi.mu(features)
        if self.cfg.shared_trunk:
            v_features = features
        else:
            v_features = self.v.trunk.fc(self.v.trunk.conv(x).repeat(rows, 1))
        value = self.v.v(v_features).squeeze(-1)
        action, logp = self._sample(mu, generator)
        return action[row], value[row], logp[row]

    def _sample(self, mu: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions drawn around the means ``mu`` (batch, act_dim), and their log-probabilities."""
        noise = torch.randn(mu.shape, generator=generator, dtype=mu.dtype)
        action = mu + torch.exp(self.pi.log_std) * noise
        return action, self.pi.log_prob(mu, action)

    @torch.no_grad()
    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """Values (batch,) of (batch, 4, 84, 84) uint8 observations."""
        return self.v(preprocess(obs, self.obs_shape))

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic actions: the policy's mean (batch, act_dim) for (batch, 4, 84, 84) uint8."""
        return self.pi(preprocess(obs, self.obs_shape))
