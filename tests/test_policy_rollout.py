"""Per-env rollouts give the lockstep rollout's numbers, bit for bit (stack/policy/rollout.py)."""

import dataclasses
from pathlib import Path

import pytest
import torch
from test_train import _comparable, _config

from stack.policy.config import NetworkConfig, PPOConfig, TrainConfig
from stack.policy.exceptions import CheckpointError
from stack.policy.networks import OBS_SHAPE, ActorCritic
from stack.policy.train import Trainer, parse_args, rollout_mode, train


@pytest.fixture(params=[1, 2], ids=["1-thread", "2-threads"])
def threads(request):
    """Torch's threads while stepping (``TrainConfig.rollout_threads``; 1 by default)."""
    before = torch.get_num_threads()
    torch.set_num_threads(request.param)
    yield request.param
    torch.set_num_threads(before)


@pytest.mark.parametrize("net", [NetworkConfig(), NetworkConfig(shared_trunk=True)], ids=["two", "shared"])
def test_a_row_of_the_batched_step_is_computed_alone_bit_for_bit(net, threads):
    ac = ActorCritic(OBS_SHAPE, 3, net, seed=3)
    ac.eval()
    images = torch.Generator().manual_seed(0)
    for trial in range(40):
        rows = 2 + trial % 3
        obs = torch.randint(0, 256, (rows, *OBS_SHAPE), generator=images, dtype=torch.uint8)
        batched_sampler = torch.Generator().manual_seed(trial)
        batched = ac.step(obs, batched_sampler)
        for row in range(rows):
            sampler = torch.Generator().manual_seed(trial)
            alone = ac.step_row(obs[row], sampler, row, rows)
            for whole, part in zip(batched, alone, strict=True):
                assert torch.equal(whole[row], part)
            assert torch.equal(sampler.get_state(), batched_sampler.get_state())


def _toy(out: Path, **changes) -> TrainConfig:
    return _config(out, **{"epochs": 2, "steps_per_epoch": 120, "num_envs": 2, **changes})


def _assert_same_run(a, b) -> None:
    assert _comparable(a.rows) == _comparable(b.rows)
    for p, q in zip(a.ac.state_dict().values(), b.ac.state_dict().values(), strict=True):
        assert torch.equal(p, q)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("num_envs", [2, 3])
def test_per_env_rollouts_train_as_lockstep_ones(tmp_path, num_envs):
    # The toy env's 20-step limit cuts episodes in every epoch: the bootstrap of cut-off episodes
    # (a batch of the envs cut at that step) and of the epoch's open ones is exercised.
    lockstep = train(_toy(tmp_path / "lockstep", num_envs=num_envs, rollout="lockstep"))
    per_env = train(_toy(tmp_path / "per_env", num_envs=num_envs, rollout="per_env"))
    assert lockstep.rows[0]["episodes"] >= 2 * num_envs
    _assert_same_run(lockstep, per_env)


@pytest.mark.timeout(120)
def test_a_run_resumes_in_the_other_rollout_mode_alike(tmp_path):
    unbroken = train(_toy(tmp_path / "unbroken", rollout="per_env"))
    first = _toy(tmp_path / "broken", epochs=1, rollout="lockstep")
    train(first)
    resumed = train(dataclasses.replace(first, epochs=2, resume=True, rollout="per_env"))
    _assert_same_run(unbroken, resumed)
    with pytest.raises(CheckpointError, match="seed"):  # other fields still have to match
        train(dataclasses.replace(first, epochs=3, resume=True, seed=1))


@pytest.mark.timeout(300)
def test_per_env_rollouts_on_the_task_give_the_lockstep_numbers(tmp_path):
    # Near starts (the curriculum) make episodes end within the epochs: reaches, grasps, leaving
    # the workspace, the step limit.
    config = TrainConfig(
        epochs=2,
        steps_per_epoch=240,
        num_envs=2,
        curriculum_epochs=2,
        progress=False,
        tensorboard=False,
        ppo=PPOConfig(train_pi_iters=3, train_v_iters=3),
    )
    lockstep = train(dataclasses.replace(config, rollout="lockstep", out_dir=tmp_path / "lockstep"))
    per_env = train(dataclasses.replace(config, rollout="per_env", out_dir=tmp_path / "per_env"))
    assert lockstep.rows[0]["episodes"] > 0
    _assert_same_run(lockstep, per_env)


def test_auto_is_per_env_while_there_is_a_core_per_env(monkeypatch):
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1}, raising=False)
    assert rollout_mode(TrainConfig(num_envs=2)) == "per_env"
    assert rollout_mode(TrainConfig(num_envs=4)) == "lockstep"
    assert rollout_mode(TrainConfig(num_envs=4, rollout="per_env")) == "per_env"
    assert rollout_mode(TrainConfig(num_envs=2, rollout="lockstep")) == "lockstep"
    assert rollout_mode(TrainConfig(num_envs=1, rollout="per_env")) == "lockstep"  # nothing to overlap


def test_the_start_line_says_how_the_envs_step(tmp_path):
    assert "2 envs (lockstep)" in Trainer(_toy(tmp_path / "a", rollout="lockstep")).describe()
    assert "3 envs (per_env)" in Trainer(_toy(tmp_path / "b", num_envs=3, rollout="per_env")).describe()
    assert "x 120 steps, 1 env;" in Trainer(_toy(tmp_path / "c", num_envs=1)).describe()


def test_the_option_is_on_the_command_line():
    assert parse_args(["--num-envs", "2", "--rollout", "lockstep"]).rollout == "lockstep"
    assert parse_args([]).rollout == "auto"
