import copy
import math

import numpy as np
import pytest
import torch

from stack.policy.config import NetworkConfig, PPOConfig
from stack.policy.exceptions import InvalidConfig, PolicyError
from stack.policy.networks import ACT_DIM, OBS_SHAPE, ActorCritic, preprocess
from stack.policy.ppo import PPO, Batch, PPOBuffer, discount_cumsum, update_dtype

# A hand-computed trajectory: gamma = 0.9, lambda = 0.5, rewards (1, 0, 2), values (0.5, 1.0, 1.5).
# TD residuals d_t = r_t + gamma * V_{t+1} - V_t with V_3 = last_val; A_t = d_t + gamma * lambda * A_{t+1}.
GAMMA, LAM = 0.9, 0.5
REWARDS = [1.0, 0.0, 2.0]
VALUES = [0.5, 1.0, 1.5]
# Cut off after the third step with V(s_3) = 2.0:
#   d = (1 + 0.9 - 0.5, 0 + 1.35 - 1.0, 2 + 1.8 - 1.5) = (1.4, 0.35, 2.3)
#   A_2 = 2.3, A_1 = 0.35 + 0.45 * 2.3 = 1.385, A_0 = 1.4 + 0.45 * 1.385 = 2.02325
#   R_2 = 2 + 0.9 * 2 = 3.8, R_1 = 0.9 * 3.8 = 3.42, R_0 = 1 + 0.9 * 3.42 = 4.078
CUT_ADV = [2.02325, 1.385, 2.3]
CUT_RET = [4.078, 3.42, 3.8]
# Terminated after the third step (last_val = 0):
#   d_2 = 2 - 1.5 = 0.5; A = (1.4 + 0.45 * 0.575, 0.35 + 0.45 * 0.5, 0.5) = (1.65875, 0.575, 0.5)
#   R = (1 + 0.9 * 1.8, 0.9 * 2, 2) = (2.62, 1.8, 2)
END_ADV = [1.65875, 0.575, 0.5]
END_RET = [2.62, 1.8, 2.0]


def _store(buffer: PPOBuffer, rewards, values) -> None:
    n = buffer.num_envs
    for r, v in zip(rewards, values, strict=True):
        buffer.store(
            np.zeros((n, *OBS_SHAPE), np.uint8),
            np.zeros((n, ACT_DIM)),
            np.full(n, r),
            np.full(n, v),
            np.zeros(n),
        )


def test_discount_cumsum():
    np.testing.assert_allclose(discount_cumsum(np.array([1.0, 2.0, 3.0]), 0.5), [1 + 1 + 0.75, 2 + 1.5, 3])


@pytest.mark.parametrize(("last_val", "adv", "ret"), [(2.0, CUT_ADV, CUT_RET), (0.0, END_ADV, END_RET)])
def test_gae_and_rewards_to_go_on_a_hand_computed_trajectory(last_val, adv, ret):
    buffer = PPOBuffer(OBS_SHAPE, ACT_DIM, steps_per_env=3, gamma=GAMMA, lam=LAM)
    _store(buffer, REWARDS, VALUES)
    buffer.finish_path(0, last_val)
    np.testing.assert_allclose(buffer.adv[0], adv, rtol=1e-6)
    np.testing.assert_allclose(buffer.ret[0], ret, rtol=1e-6)


def test_paths_are_independent_and_advantages_normalised_over_the_batch():
    buffer = PPOBuffer(OBS_SHAPE, ACT_DIM, steps_per_env=6, gamma=GAMMA, lam=LAM)
    _store(buffer, REWARDS, VALUES)
    buffer.finish_path(0, 0.0)
    _store(buffer, REWARDS, VALUES)
    buffer.finish_path(0, 2.0)
    np.testing.assert_allclose(buffer.adv[0], END_ADV + CUT_ADV, rtol=1e-6)
    np.testing.assert_allclose(buffer.ret[0], END_RET + CUT_RET, rtol=1e-6)
    batch = buffer.get()
    raw = np.array(END_ADV + CUT_ADV)
    np.testing.assert_allclose(batch.adv.numpy(), (raw - raw.mean()) / raw.std(), rtol=1e-5)
    assert batch.adv.mean().item() == pytest.approx(0.0, abs=1e-6)
    assert batch.adv.std(unbiased=False).item() == pytest.approx(1.0, rel=1e-5)
    np.testing.assert_allclose(batch.ret.numpy(), END_RET + CUT_RET, rtol=1e-6)


def test_vector_envs_keep_their_own_paths():
    buffer = PPOBuffer(OBS_SHAPE, ACT_DIM, steps_per_env=3, num_envs=2, gamma=GAMMA, lam=LAM)
    _store(buffer, REWARDS, VALUES)
    buffer.finish_path(1, 0.0)
    buffer.finish_path(0, 2.0)
    np.testing.assert_allclose(buffer.adv, [CUT_ADV, END_ADV], rtol=1e-6)
    batch = buffer.get()
    assert batch.obs.shape == (6, *OBS_SHAPE)
    np.testing.assert_allclose(batch.ret.numpy(), CUT_RET + END_RET, rtol=1e-6)


def test_buffer_refuses_overflow_and_unfinished_paths():
    buffer = PPOBuffer(OBS_SHAPE, ACT_DIM, steps_per_env=3)
    _store(buffer, REWARDS, VALUES)
    with pytest.raises(PolicyError, match="full"):
        _store(buffer, [0.0], [0.0])
    with pytest.raises(PolicyError, match="finish_path"):
        buffer.get()


# --- the update, on a tiny fixed batch -------------------------------------------------------------

N = 64


def _setup(**ppo_kwargs) -> tuple[ActorCritic, PPO, Batch]:
    ac = ActorCritic(seed=0)
    generator = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 256, (N, *OBS_SHAPE), dtype=torch.uint8, generator=generator)
    act, _, logp = ac.step(obs, generator)
    adv = torch.where(torch.arange(N) % 2 == 0, 1.0, -1.0)
    ret = torch.randn(N, generator=generator)
    # float32 unless a test names another precision: these tests check the arithmetic itself.
    cfg = PPOConfig(**{"precision": "float32", **ppo_kwargs})
    return ac, PPO(ac, cfg), Batch(obs=obs, act=act, ret=ret, adv=adv, logp=logp)


def _logp(ac: ActorCritic, batch: Batch) -> torch.Tensor:
    with torch.no_grad():
        x = preprocess(batch.obs)
        return ac.pi.log_prob(ac.pi(x), batch.act)


def _surrogate(ac: ActorCritic, batch: Batch, eps: float) -> float:
    ratio = torch.exp(_logp(ac, batch) - batch.logp)
    return torch.min(ratio * batch.adv, ratio.clamp(1 - eps, 1 + eps) * batch.adv).mean().item()


def test_loss_is_the_negative_clipped_surrogate():
    ac, ppo, batch = _setup()
    with torch.no_grad():
        ac.pi.log_std.add_(0.3)  # ratios away from 1, some beyond the clip range
    loss, kl, clipfrac = ppo.loss_pi(preprocess(batch.obs), batch.act, batch.adv, batch.logp)
    ratio = torch.exp(_logp(ac, batch) - batch.logp)
    assert loss.item() == pytest.approx(-_surrogate(ac, batch, 0.2), rel=1e-6)
    assert kl == pytest.approx((batch.logp - _logp(ac, batch)).mean().item(), rel=1e-5)
    assert clipfrac == pytest.approx(((ratio - 1).abs() > 0.2).float().mean().item())
    assert 0.0 < clipfrac < 1.0


def test_one_policy_step_raises_the_clipped_objective_in_the_direction_of_the_advantage():
    ac, ppo, batch = _setup(train_pi_iters=1, train_v_iters=0, target_kl=1e9, pi_lr=1e-3)
    before = _surrogate(ac, batch, 0.2)
    stats = ppo.update(batch)
    assert stats.pi_steps == 1
    assert _surrogate(ac, batch, 0.2) > before
    change = _logp(ac, batch) - batch.logp
    assert change[batch.adv > 0].mean() > 0 > change[batch.adv < 0].mean()
    assert stats.loss_pi == pytest.approx(-before, abs=1e-6)


def _grads(
    ppo: PPO, batch: Batch, logp_old: torch.Tensor, rows: torch.Tensor, scale: float
) -> list[torch.Tensor]:
    ppo.pi_optimizer.zero_grad()
    x = preprocess(batch.obs[rows])
    loss, _, _ = ppo.loss_pi(x, batch.act[rows], batch.adv[rows], logp_old[rows])
    (loss * scale).backward()
    return [p.grad.clone() if p.grad is not None else torch.zeros_like(p) for p in ppo.ac.pi.parameters()]


def test_samples_beyond_the_clip_range_in_the_advantage_direction_give_no_gradient():
    ac, ppo, batch = _setup()
    logp_now = _logp(ac, batch)
    positive, negative = batch.adv > 0, batch.adv < 0
    everything = torch.arange(N)
    # Ratio 1.49 > 1 + 0.2 where A > 0: clipped, so only the A < 0 samples should pull.
    logp_old = logp_now - 0.4 * positive
    only_negative = _grads(
        ppo, batch, logp_old, torch.nonzero(negative).squeeze(1), negative.sum().item() / N
    )
    for full, part in zip(_grads(ppo, batch, logp_old, everything, 1.0), only_negative, strict=True):
        torch.testing.assert_close(full, part, rtol=1e-4, atol=1e-7)
    # And ratio 0.67 < 1 - 0.2 where A < 0 as well: every sample is clipped, no gradient at all.
    logp_old = logp_now - 0.4 * positive + 0.4 * negative
    assert all(g.abs().max() == 0 for g in _grads(ppo, batch, logp_old, everything, 1.0))
    # Without clipping the same ratios do pull.
    ppo.cfg = PPOConfig(clip_ratio=1e6)
    assert any(g.abs().max() > 0 for g in _grads(ppo, batch, logp_old, everything, 1.0))


def test_policy_steps_stop_once_kl_exceeds_one_and_a_half_times_the_target():
    target_kl, lr = 0.01, 3e-3
    ac, ppo, batch = _setup(train_pi_iters=80, train_v_iters=0, target_kl=target_kl, pi_lr=lr)
    # The same loop written out: Spinning Up's check before each step.
    ref = copy.deepcopy(ac)
    optimizer = torch.optim.Adam(ref.pi.parameters(), lr=lr)
    x = preprocess(batch.obs)
    ref_steps, ref_kl = 0, 0.0
    for _ in range(80):
        optimizer.zero_grad()
        logp = ref.pi.log_prob(ref.pi(x), batch.act)
        ref_kl = (batch.logp - logp).mean().item()
        if ref_kl > 1.5 * target_kl:
            break
        ratio = torch.exp(logp - batch.logp)
        (-torch.min(ratio * batch.adv, ratio.clamp(0.8, 1.2) * batch.adv).mean()).backward()
        optimizer.step()
        ref_steps += 1

    stats = ppo.update(batch)
    assert 1 < ref_steps < 80
    assert stats.stopped_early
    assert stats.pi_steps == ref_steps
    assert stats.kl == pytest.approx(ref_kl, rel=1e-5)
    assert stats.kl > 1.5 * target_kl
    # The parameters are those after the last step taken: their KL is the one reported.
    assert (batch.logp - _logp(ac, batch)).mean().item() == pytest.approx(stats.kl, rel=1e-5)
    for p, q in zip(ac.pi.parameters(), ref.pi.parameters(), strict=True):
        torch.testing.assert_close(p, q)


def test_a_tiny_target_kl_stops_after_the_first_step_and_value_steps_still_run():
    _, ppo, batch = _setup(train_pi_iters=80, train_v_iters=20, target_kl=1e-4, pi_lr=0.05)
    stats = ppo.update(batch)
    assert stats.pi_steps == 1
    assert stats.stopped_early
    assert stats.v_steps == 20


def test_without_early_stop_all_policy_steps_are_taken():
    _, ppo, batch = _setup(train_pi_iters=12, train_v_iters=3, target_kl=1e9)
    stats = ppo.update(batch)
    assert (stats.pi_steps, stats.v_steps, stats.stopped_early) == (12, 3, False)


def test_value_steps_fit_the_rewards_to_go():
    ac, ppo, batch = _setup(train_pi_iters=0, train_v_iters=80)
    stats = ppo.update(batch)
    loss_after = (ac.value(batch.obs) - batch.ret).pow(2).mean().item()
    assert stats.v_steps == 80
    assert loss_after < 0.5 * stats.loss_v
    assert stats.delta_loss_v < 0


def test_separate_optimisers_update_only_their_network():
    ac, ppo, batch = _setup(train_pi_iters=5, train_v_iters=0, target_kl=1e9)
    critic = copy.deepcopy(ac.v.state_dict())
    ppo.update(batch)
    assert all(torch.equal(critic[k], v) for k, v in ac.v.state_dict().items())

    ac, ppo, batch = _setup(train_pi_iters=0, train_v_iters=5)
    actor = copy.deepcopy(ac.pi.state_dict())
    ppo.update(batch)
    assert all(torch.equal(actor[k], v) for k, v in ac.pi.state_dict().items())
    assert ppo.pi_optimizer is not ppo.v_optimizer


def test_minibatch_updates_take_passes_over_shuffled_minibatches_reproducibly():
    params = []
    for _ in range(2):
        ac, ppo, batch = _setup(train_pi_iters=2, train_v_iters=3, minibatch_size=16, target_kl=1e9)
        stats = ppo.update(batch, torch.Generator().manual_seed(7))
        assert (stats.pi_steps, stats.v_steps) == (2 * N // 16, 3 * N // 16)
        params.append([p.detach().clone() for p in ac.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*params, strict=True))


def test_bf16_losses_track_the_float32_ones():
    ac, ppo32, batch = _setup()
    ppo16 = PPO(ac, PPOConfig(precision="bfloat16"))
    with torch.no_grad():
        ac.pi.log_std.add_(0.3)
    x32, x16 = preprocess(batch.obs), preprocess(batch.obs, dtype=torch.bfloat16)
    assert x16.dtype == torch.bfloat16
    torch.testing.assert_close(x16.float(), x32, rtol=4e-3, atol=0)
    loss32, kl32, _ = ppo32.loss_pi(x32, batch.act, batch.adv, batch.logp)
    loss16, kl16, _ = ppo16.loss_pi(x16, batch.act, batch.adv, batch.logp)
    assert loss16.dtype == torch.float32
    assert loss16.item() == pytest.approx(loss32.item(), abs=0.01)
    assert kl16 == pytest.approx(kl32, abs=0.01)
    v32, v16 = ppo32.loss_v(x32, batch.ret), ppo16.loss_v(x16, batch.ret)
    assert v16.dtype == torch.float32
    assert v16.item() == pytest.approx(v32.item(), rel=0.02)


def test_bf16_steps_move_both_objectives_the_right_way():
    ac, ppo, batch = _setup(
        train_pi_iters=1, train_v_iters=40, target_kl=1e9, pi_lr=1e-3, precision="bfloat16"
    )
    assert ppo.dtype == torch.bfloat16
    before = _surrogate(ac, batch, 0.2)
    stats = ppo.update(batch)
    assert _surrogate(ac, batch, 0.2) > before
    assert all(p.dtype == torch.float32 for p in ac.parameters())
    loss_after = (ac.value(batch.obs) - batch.ret).pow(2).mean().item()
    assert loss_after < 0.7 * stats.loss_v


def test_precision_auto_resolves_to_a_real_format():
    assert update_dtype("auto") in (torch.bfloat16, torch.float32)
    assert update_dtype("float32") == torch.float32
    assert update_dtype("bfloat16") == torch.bfloat16


def test_bad_ppo_config_is_refused():
    with pytest.raises(InvalidConfig, match="gamma"):
        PPOConfig(gamma=1.5)
    with pytest.raises(InvalidConfig, match="minibatch_size"):
        PPOConfig(minibatch_size=0)
    with pytest.raises(InvalidConfig, match="precision"):
        PPOConfig(precision="float16")  # type: ignore[arg-type]
    # An infinite rate made every weight NaN in the first step, and training went on (exit 0).
    with pytest.raises(InvalidConfig, match="pi_lr = inf"):
        PPOConfig(pi_lr=math.inf)
    with pytest.raises(InvalidConfig, match="vf_lr = 1e"):
        PPOConfig(vf_lr=1e300)
    with pytest.raises(InvalidConfig, match="pi_lr = nan"):
        PPOConfig(pi_lr=math.nan)
    with pytest.raises(InvalidConfig, match="target_kl"):
        PPOConfig(target_kl=math.inf)
    with pytest.raises(InvalidConfig, match="log_std_init"):
        NetworkConfig(log_std_init=math.inf)


def test_minibatch_updates_log_the_whole_batchs_losses_before_and_after():
    _, ppo, batch = _setup(train_pi_iters=2, train_v_iters=3, minibatch_size=16, target_kl=1e9)
    x = preprocess(batch.obs)
    with torch.no_grad():
        before = ppo.loss_pi(x, batch.act, batch.adv, batch.logp)[0].item(), ppo.loss_v(x, batch.ret).item()
    stats = ppo.update(batch, torch.Generator().manual_seed(7))
    with torch.no_grad():
        after = ppo.loss_pi(x, batch.act, batch.adv, batch.logp)[0].item(), ppo.loss_v(x, batch.ret).item()
    assert (stats.loss_pi, stats.loss_v) == pytest.approx(before, abs=1e-6)
    assert stats.delta_loss_pi == pytest.approx(after[0] - before[0], abs=1e-6)
    assert stats.delta_loss_v == pytest.approx(after[1] - before[1], abs=1e-6)
    assert stats.delta_loss_pi < 0 and stats.delta_loss_v < 0  # both objectives improved
