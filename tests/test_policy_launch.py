"""The closed loop across real processes: sim, IK and policy nodes on loopback, in lockstep,
end each episode where the same episode ends in one process."""

import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import stack
from stack.bus import ik_node
from stack.bus.launch import NodeProcess
from stack.policy import launch
from stack.policy.checkpoint import env_record, load_checkpoint, load_policy, save_checkpoint
from stack.policy.config import TrainConfig
from stack.policy.env import EnvConfig
from stack.policy.evaluate import episode_seeds
from stack.policy.exceptions import CheckpointError
from stack.policy.launch import ClosedLoop, node_commands
from stack.policy.serve import CheckpointPolicy, load_servable
from stack.policy.train import train


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A policy after one tiny epoch of training (how well it grasps is not the point here)."""
    out = tmp_path_factory.mktemp("policy")
    train(TrainConfig(epochs=1, steps_per_epoch=50, out_dir=out, tensorboard=False, progress=False))
    return out / "checkpoint.pt"


def one_process_episode(path: Path, seed: int) -> dict:
    policy = load_policy(path)
    env = gym.make(stack.ENV_ID)
    obs, info = env.reset(seed=seed)
    steps, done = 0, False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        steps += 1
        done = terminated or truncated
    env.close()
    return {
        "steps": steps,
        "outcome": info["outcome"],
        "success": info["is_success"],
        "tcp": info["tcp_position"],
    }


def test_lockstep_loop_over_the_bus_equals_one_process(checkpoint: Path, tmp_path) -> None:
    loop = ClosedLoop(checkpoint, tmp_path)
    try:
        loop.wait_until_up(timeout=60)
        for seed in episode_seeds(0, 2):
            end = loop.episode(seed, timeout=120)
            reference = one_process_episode(checkpoint, seed)
            assert end["steps"] == reference["steps"]
            assert end["outcome"] == reference["outcome"]
            assert end["success"] is reference["success"]
            np.testing.assert_allclose(end["tcp"], reference["tcp"], atol=1e-6)
    finally:
        loop.close()


@pytest.mark.parametrize(
    ("content", "says"), [(None, "stack.policy.train"), (b"not a policy", "cannot be read")]
)
def test_launcher_refuses_a_missing_or_damaged_checkpoint_before_any_node(tmp_path, content, says) -> None:
    checkpoint = tmp_path / "policy.pt"
    if content is not None:
        checkpoint.write_bytes(content)
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "stack.policy.launch",
            "--logs",
            str(tmp_path),
            "--checkpoint",
            str(checkpoint),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "policy.pt" in done.stderr and says in done.stderr
    assert "Traceback" not in done.stderr
    assert not list(tmp_path.glob("*.log")), "no node may start"


def test_the_launched_ik_node_solves_as_the_task_does(tmp_path) -> None:
    """The launcher gives the IK node the env's own IK configuration, field for field."""
    command = node_commands(tmp_path / "policy.pt")["ik"]
    assert command[:2] == ["-m", "stack.bus.ik_node"]
    node = ik_node.ik_config_from_args(ik_node.parser().parse_args(command[2:]))
    assert node == EnvConfig().task_ik
    assert EnvConfig(max_step_m=0.03).task_ik.max_step == pytest.approx(0.03 * 3**0.5)


def test_the_policy_node_refuses_a_damaged_checkpoint_in_one_line(tmp_path) -> None:
    checkpoint = tmp_path / "policy.pt"
    checkpoint.write_bytes(b"not a policy")
    done = subprocess.run(
        [sys.executable, "-m", "stack.policy.serve", "--checkpoint", str(checkpoint), "--duration", "5"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "cannot be read" in done.stderr and str(checkpoint) in done.stderr
    assert "Traceback" not in done.stderr


def test_a_loop_that_fails_half_way_through_its_start_leaves_no_node_running(tmp_path, monkeypatch):
    sleeper = ["-c", "import time; time.sleep(60)"]
    monkeypatch.setattr(
        launch, "node_commands", lambda checkpoint: dict.fromkeys(("arm", "ik", "policy"), sleeper)
    )
    started: list[NodeProcess] = []
    start = NodeProcess.start

    def recorded_start(self: NodeProcess, *args: Any, **kwargs: Any) -> NodeProcess:
        started.append(self)
        return start(self, *args, **kwargs)

    def no_bus(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("the bus session could not open")

    monkeypatch.setattr(NodeProcess, "start", recorded_start)
    monkeypatch.setattr(launch, "Node", no_bus)
    with pytest.raises(RuntimeError, match="could not open"):
        ClosedLoop(tmp_path / "policy.pt", tmp_path)
    assert len(started) == 3 and not any(process.running() for process in started)


def test_a_checkpoint_of_another_task_is_refused_before_a_node_starts(checkpoint, tmp_path):
    """A policy trained on another env (a toy one, say) would act on that env's terms."""
    payload = load_checkpoint(checkpoint)
    payload["config"] = {**payload["config"], "env_id": "point_env:PointTarget-v0"}
    other = tmp_path / "other.pt"
    save_checkpoint(other, payload)
    with pytest.raises(CheckpointError, match="trained for another task: env_id 'point_env:PointTarget-v0'"):
        load_servable(other)
    assert launch.main(["--checkpoint", str(other), "--episodes", "1", "--logs", str(tmp_path / "logs")]) == 2
    assert not (tmp_path / "logs").exists()  # refused before any node started


def test_a_clean_run_removes_its_temporary_logs(checkpoint, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert launch.main(["--checkpoint", str(checkpoint), "--episodes", "1"]) == 0
    assert "kept if the run fails" in capsys.readouterr().out
    assert not list(tmp_path.glob("stack-loop-*"))


def test_a_run_keeps_its_envs_settings_and_serve_says_where_they_differ(checkpoint, tmp_path, capsys):
    payload = load_checkpoint(checkpoint)
    trained_in = env_record(gym.make(stack.ENV_ID, reward_mode=payload["config"]["reward_mode"]))
    assert payload["env"] == trained_in
    assert trained_in is not None and trained_in["camera"] == "'wrist'"
    assert "sim.wrist_camera.width" in trained_in and "max_step_m" in trained_in
    CheckpointPolicy(checkpoint)
    assert "other settings" not in capsys.readouterr().err
    payload["env"] = {**trained_in, "max_step_m": "0.03", "camera": "'scene'"}
    moved = tmp_path / "moved.pt"
    save_checkpoint(moved, payload)
    CheckpointPolicy(moved)
    err = capsys.readouterr().err
    assert f"checkpoint {moved} was trained in an env with other settings" in err
    assert "camera: 'scene' -> 'wrist'; max_step_m: 0.03 -> 0.04" in err
