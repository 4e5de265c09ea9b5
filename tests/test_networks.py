import math

import pytest
import torch
from torch import nn

from stack.policy.config import NetworkConfig
from stack.policy.exceptions import InvalidConfig, InvalidObservation
from stack.policy.networks import ACT_DIM, OBS_SHAPE, ActorCritic, preprocess


def _obs(batch: int, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (batch, *OBS_SHAPE), dtype=torch.uint8, generator=generator)


@pytest.mark.parametrize("shared", [False, True])
def test_each_network_is_three_convs_a_pool_and_a_fully_connected_layer_with_tanh(shared):
    ac = ActorCritic(cfg=NetworkConfig(shared_trunk=shared))
    for net in (ac.pi, ac.v):
        trunk_layers = list(net.trunk.modules())
        assert sum(isinstance(m, nn.Conv2d) for m in trunk_layers) == 3
        assert sum(isinstance(m, nn.MaxPool2d) for m in trunk_layers) == 1
        assert sum(isinstance(m, nn.Linear) for m in trunk_layers) == 1
        activations = [
            m for m in net.modules() if isinstance(m, nn.Tanh | nn.ReLU | nn.ELU | nn.GELU | nn.Sigmoid)
        ]
        assert len(activations) == 4
        assert all(isinstance(m, nn.Tanh) for m in activations)


def test_default_trunk_sizes_follow_the_config():
    ac = ActorCritic()
    convs = [m for m in ac.pi.trunk.modules() if isinstance(m, nn.Conv2d)]
    assert [c.out_channels for c in convs] == [8, 16, 16]
    x = preprocess(_obs(2))
    shapes = []
    for layer in ac.pi.trunk.conv:
        x = layer(x)
        if isinstance(layer, nn.Conv2d | nn.MaxPool2d):
            shapes.append(tuple(x.shape[1:]))
    assert shapes == [(8, 21, 21), (16, 10, 10), (16, 8, 8), (16, 4, 4)]


def test_outputs_have_the_action_and_value_shapes():
    ac = ActorCritic()
    obs = _obs(5)
    action, value, logp = ac.step(obs, torch.Generator().manual_seed(1))
    assert action.shape == (5, ACT_DIM)
    assert value.shape == (5,)
    assert logp.shape == (5,)
    assert ac.act(obs).shape == (5, ACT_DIM)
    assert ac.value(obs).shape == (5,)


def test_log_std_is_one_parameter_per_action_dim_independent_of_the_state():
    ac = ActorCritic(cfg=NetworkConfig(log_std_init=-0.5))
    assert isinstance(ac.pi.log_std, nn.Parameter)
    assert torch.equal(ac.pi.log_std.detach(), torch.full((ACT_DIM,), -0.5))
    assert math.isclose(
        ac.pi.entropy().item(), ACT_DIM * (0.5 + 0.5 * math.log(2 * math.pi) - 0.5), rel_tol=1e-6
    )


def test_log_prob_is_the_gaussian_log_density():
    ac = ActorCritic()
    with torch.no_grad():
        ac.pi.log_std.copy_(torch.tensor([-0.3, 0.1, 0.4]))
    obs = _obs(7)
    action, _, logp = ac.step(obs, torch.Generator().manual_seed(2))
    mu = ac.act(obs)
    reference = torch.distributions.Normal(mu, ac.pi.log_std.exp()).log_prob(action).sum(-1)
    torch.testing.assert_close(logp, reference, rtol=1e-5, atol=1e-5)


def test_samples_spread_around_the_mean_with_the_policy_std():
    ac = ActorCritic()
    obs = _obs(1).expand(4000, *OBS_SHAPE).contiguous()
    action, _, _ = ac.step(obs, torch.Generator().manual_seed(3))
    mean = ac.act(obs[:1])[0]
    std = ac.pi.log_std.exp().detach()
    torch.testing.assert_close(action.mean(0), mean, atol=4 * std.max().item() / math.sqrt(4000), rtol=0)
    torch.testing.assert_close(action.std(0), std, rtol=0.05, atol=0)


def test_the_same_seed_gives_the_same_weights_and_samples():
    a, b, c = ActorCritic(seed=4), ActorCritic(seed=4), ActorCritic(seed=5)
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(pa, pb), name
    assert not torch.equal(a.pi.mu.weight, c.pi.mu.weight)
    assert not torch.equal(a.v.v.weight, c.v.v.weight)
    obs = _obs(3)
    sample_a = a.step(obs, torch.Generator().manual_seed(9))[0]
    sample_b = b.step(obs, torch.Generator().manual_seed(9))[0]
    assert torch.equal(sample_a, sample_b)


def test_actor_and_critic_are_separate_networks_by_default():
    ac = ActorCritic()
    pi_params = {id(p) for p in ac.pi.parameters()}
    v_params = {id(p) for p in ac.v.parameters()}
    assert ac.pi.trunk is not ac.v.trunk
    assert not pi_params & v_params


def test_shared_trunk_shares_the_trunk_and_keeps_the_heads_apart():
    ac = ActorCritic(cfg=NetworkConfig(shared_trunk=True))
    assert ac.pi.trunk is ac.v.trunk
    shared = {id(p) for p in ac.pi.parameters()} & {id(p) for p in ac.v.parameters()}
    assert shared == {id(p) for p in ac.pi.trunk.parameters()}
    obs = _obs(4)
    _, value, _ = ac.step(obs, torch.Generator().manual_seed(0))
    torch.testing.assert_close(value, ac.value(obs))


def test_preprocess_scales_to_unit_range_channels_last():
    obs = torch.zeros((2, *OBS_SHAPE), dtype=torch.uint8)
    obs[0, 0, 0, 0] = 255
    obs[1, 3, 83, 83] = 51
    x = preprocess(obs)
    assert x.dtype == torch.float32
    assert x.is_contiguous(memory_format=torch.channels_last)
    assert x[0, 0, 0, 0].item() == 1.0
    assert x[1, 3, 83, 83].item() == pytest.approx(0.2)
    assert x.sum().item() == pytest.approx(1.2)


@pytest.mark.parametrize(
    "obs",
    [
        torch.zeros((2, *OBS_SHAPE), dtype=torch.float32),
        torch.zeros((2, 3, 84, 84), dtype=torch.uint8),
        torch.zeros(OBS_SHAPE, dtype=torch.uint8),
        torch.zeros((2, 84, 84, 4), dtype=torch.uint8),
    ],
)
def test_wrong_observations_are_refused_with_the_expected_shape(obs):
    with pytest.raises(InvalidObservation, match=r"expected \(batch, 4, 84, 84\) uint8"):
        ActorCritic().act(obs)


def test_bad_network_config_is_refused():
    with pytest.raises(InvalidConfig, match="channels"):
        NetworkConfig(channels=(8, 16))  # type: ignore[arg-type]
    with pytest.raises(InvalidConfig, match="hidden"):
        NetworkConfig(hidden=0)
    with pytest.raises(InvalidConfig, match="leave nothing of a 84x84 image"):
        ActorCritic(cfg=NetworkConfig(kernels=(9, 9, 9), strides=(4, 4, 4)))
