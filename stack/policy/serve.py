"""``python -m stack.policy.serve``: the trained policy as a bus node.

Camera images (and depth) in, through the same perception the policy was trained on; the TCP
move (dx, dy, dz) [m] out, scaled as the environment scales actions.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from stack import ENV_ID, cli
from stack.bus.messages import CameraImage
from stack.bus.node import HelpFormatter, add_run_arguments, configure_logging, stop_on_interrupt
from stack.bus.policy_node import PolicyNode, PolicyNodeConfig
from stack.bus.session import add_bus_arguments, bus_config_from_args
from stack.perception import ObservationProcessor, make_processor
from stack.policy.checkpoint import Policy, settings_record
from stack.policy.config import TrainConfig
from stack.policy.env import EnvConfig
from stack.policy.evaluate import SHIPPED_CHECKPOINT, load_for_eval, warn_env_changes
from stack.policy.exceptions import CheckpointError
from stack.policy.networks import ACT_DIM


def load_servable(
    checkpoint: Path, env: EnvConfig | None = None
) -> tuple[Policy, TrainConfig, ObservationProcessor]:
    """The checkpoint's policy, training config and perception, if it was trained for the node's task.

    Raises:
        CheckpointError: as ``load_for_eval``, or for a policy of another env, observation size or
            action size (its network would fail on every frame, or act on another task's terms).
    """
    actor, train_config = load_for_eval(checkpoint)
    env = env if env is not None else EnvConfig()
    trained = dataclasses.replace(env, obs_mode=train_config.obs_mode)
    processor = make_processor(trained.observation_perception)
    found = {"env_id": train_config.env_id, "obs_shape": tuple(actor.obs_shape), "act_dim": actor.ac.act_dim}
    wanted = {"env_id": ENV_ID, "obs_shape": tuple(processor.observation_shape), "act_dim": ACT_DIM}
    differing = [
        f"{key} {found[key]!r} (the node needs {wanted[key]!r})" for key in found if found[key] != wanted[key]
    ]
    if differing:
        raise CheckpointError(
            f"checkpoint {checkpoint} was trained for another task: {'; '.join(differing)}. Serve a "
            f"checkpoint that `python -m stack.policy.train` wrote for {ENV_ID}"
        )
    return actor, train_config, processor


class CheckpointPolicy:
    """A trained actor behind the policy node: frames -> observation -> mean action -> TCP move."""

    def __init__(self, checkpoint: Path, env: EnvConfig | None = None) -> None:
        # One image per call: a second thread costs more than it saves, many times more when busy.
        torch.set_num_threads(1)
        self.env = env if env is not None else EnvConfig()
        self.actor, train_config, self.processor = load_servable(checkpoint, self.env)
        # The node scales actions and makes observations as this env does; say where it differs.
        serving = dataclasses.replace(
            self.env, reward_mode=train_config.reward_mode, obs_mode=train_config.obs_mode
        )
        warn_env_changes(
            self.actor.env,
            settings_record(serving),
            f"checkpoint {checkpoint}",
            "serving it with this env's action scale and perception",
        )
        self.needs_depth = train_config.obs_mode == "rgbd"
        self._started = False

    def reset(self) -> None:
        """A new episode: the next frame restarts the frame stack."""
        self._started = False

    def __call__(self, image: CameraImage, depth: CameraImage | None) -> NDArray[np.float64]:
        rgb = image.data
        depth_m = depth.data if depth is not None else None
        if self._started:
            obs = self.processor.step(rgb, depth_m)
        else:
            obs = self.processor.reset(rgb, depth_m)
            self._started = True
        return np.asarray(self.actor(obs), dtype=np.float64) * self.env.max_step_m


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m stack.policy.serve",
        description="Serve a trained PPO policy on the bus: camera images in, Cartesian commands out.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument(
        "--checkpoint", type=Path, default=SHIPPED_CHECKPOINT, help="checkpoint.pt of a training run"
    )
    parser.add_argument("--name", default="policy", help="node name seen by the tools")
    add_run_arguments(parser)
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    stop_on_interrupt()
    try:
        policy = CheckpointPolicy(args.checkpoint)
    except CheckpointError as error:
        logging.getLogger(args.name).error("%s", error)
        raise SystemExit(2) from None
    config = PolicyNodeConfig(name=args.name, depth=policy.needs_depth)
    PolicyNode(policy, config, bus_config_from_args(args)).serve(args.duration)


if __name__ == "__main__":
    cli.run(main)
