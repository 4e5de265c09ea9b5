"""Training checkpoints (atomic write, validated read) and the trained actor as an inference callable.

A checkpoint is one ``torch.save`` file holding plain values only, so it loads with
``weights_only=True``: the format name and version, the run's :class:`TrainConfig` as a dict, the
number of completed epochs, the network and optimiser states, every random state (python, torch,
the action sampler), the per-epoch log rows and the number format the updates ran in
(``update_dtype``; ``--ppo.precision auto`` means bf16 on some CPUs and float32 on others, and a
resumed run keeps its checkpoint's), and the settings of the env it was trained in (``env``: its
cameras, physics, perception, action scale, ...; see :func:`env_record`), so that a test, a served
policy or a resumed run in an env with other settings says so. Env states need no saving: every
epoch starts with env resets seeded from (seed, epoch).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import pickle
import random
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from stack.policy.config import TrainConfig, config_from_dict, config_to_dict
from stack.policy.exceptions import CheckpointError, InvalidConfig
from stack.policy.networks import ActorCritic
from stack.policy.ppo import UPDATE_DTYPES

FORMAT = "stack.policy.ppo"
"""Value of a checkpoint's ``format`` key."""
VERSION = 1
"""Value of a checkpoint's ``version`` key; bumped when the layout changes."""
KEYS = (
    "format",
    "version",
    "config",
    "obs_shape",
    "act_dim",
    "epoch",
    "model",
    "pi_optimizer",
    "v_optimizer",
    "rng",
    "log_rows",
)
"""Keys every checkpoint holds."""
RESUMABLE_FIELDS = ("epochs", "out_dir", "resume", "progress", "tensorboard", "rollout")
"""TrainConfig fields that may differ between a checkpoint and the run that resumes it; every other
field changes the result and must match."""
KINDS: dict[str, type | tuple[type, ...]] = {
    "config": dict,
    "obs_shape": (list, tuple),
    "act_dim": int,
    "epoch": int,
    "model": dict,
    "pi_optimizer": dict,
    "v_optimizer": dict,
    "rng": dict,
    "log_rows": list,
}
"""Type of each key's value in a checkpoint (``format`` and ``version`` are checked by value)."""
RNG_KEYS = ("python", "torch", "sampler")
"""Keys of a checkpoint's ``rng`` dict (see :func:`rng_state`)."""

CheckpointUse = Literal["resume", "init_from", "load"]
"""What a checkpoint is read for, which decides the fix an error suggests."""
_FIXES: dict[CheckpointUse, tuple[str, str]] = {
    "resume": (
        "check --out-dir, or start a new run without --resume",
        "Delete it (and --resume from an intact copy) or start a new run in another --out-dir",
    ),
    "init_from": ("check the path given to --init-from", "Warm-start from an intact checkpoint"),
    "load": (
        "check the path given to --checkpoint",
        "Pass --checkpoint of an intact run of `python -m stack.policy.train`",
    ),
}
"""Per use: the fix for a missing file, and for an unreadable one."""


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` to ``path`` atomically: a temporary file in the same folder, then ``os.replace``.

    A run killed while writing leaves the previous checkpoint intact.
    """
    path = Path(path)
    missing = [key for key in KEYS if key not in payload]
    if missing:
        raise CheckpointError(f"refusing to write checkpoint {path}: payload lacks {missing}")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as file:
        torch.save(payload, file)
        file.flush()
        os.fsync(file.fileno())
    os.replace(tmp, path)


def _reason(error: Exception) -> str:
    """One line on why torch.load failed (torch's own messages run to paragraphs of advice)."""
    if isinstance(error, pickle.UnpicklingError):
        # torch's text suggests weights_only=False, which would run whatever code the file holds.
        return "UnpicklingError: its data are not tensors and plain values"
    lines = str(error).strip().splitlines()
    return f"{type(error).__name__}: {lines[0][:200]}" if lines else type(error).__name__


def load_checkpoint(path: Path, use: CheckpointUse = "resume") -> dict[str, Any]:
    """Read and validate a checkpoint written by :func:`save_checkpoint`, to ``use`` it.

    Raises:
        CheckpointError: the file is missing, unreadable (truncated, corrupt, not a torch file), of
            another format or version, lacks keys or holds the wrong kind of value in one; the
            message names the file and the fix for this ``use``.
    """
    path = Path(path)
    missing_fix, unreadable_fix = _FIXES[use]
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}; {missing_fix}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many types for a damaged file
        raise CheckpointError(
            f"checkpoint {path} cannot be read ({_reason(error)}); the file is truncated, "
            f"corrupt or not a checkpoint of this trainer. {unreadable_fix}"
        ) from error
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(
            f"{path} is not a PPO checkpoint of stack.policy (format {found!r}, expected {FORMAT!r}); "
            "point to the checkpoint.pt that stack.policy.train wrote"
        )
    if payload.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {payload.get('version')!r}, this code reads version "
            f"{VERSION}; load it with the version of the code that wrote it, or retrain"
        )
    missing = [key for key in KEYS if key not in payload]
    if missing:
        raise CheckpointError(
            f"checkpoint {path} lacks {missing}; it is damaged: retrain or use another copy"
        )
    wrong = [
        f"{key} ({type(payload[key]).__name__})"
        for key, kind in KINDS.items()
        if not isinstance(payload[key], kind) or isinstance(payload[key], bool)
    ]
    if not wrong and any(key not in payload["rng"] for key in RNG_KEYS):
        wrong = [f"rng (keys {sorted(payload['rng'])}, expected {list(RNG_KEYS)})"]
    if wrong:
        raise CheckpointError(
            f"checkpoint {path} holds the wrong kind of value in {', '.join(wrong)}; it is damaged: "
            "retrain or use another copy"
        )
    try:
        config_from_dict(payload["config"])
    except InvalidConfig as error:
        raise CheckpointError(f"checkpoint {path}: {error}; retrain with this code") from error
    return payload


def recorded_update_dtype(payload: dict[str, Any], path: Path) -> str | None:
    """The number format the run's updates ran in (``bfloat16``, ``float32``), None if not recorded.

    Checkpoints written before the record have none.

    Raises:
        CheckpointError: the record is not a known format.
    """
    name = payload.get("update_dtype")
    if name is not None and name not in UPDATE_DTYPES:
        raise CheckpointError(
            f"checkpoint {path} records updates in {name!r}, not one of {sorted(UPDATE_DTYPES)}; "
            "it is damaged: retrain or use another copy"
        )
    return name


def checkpoint_config(payload: dict[str, Any]) -> TrainConfig:
    """The :class:`TrainConfig` of the run that wrote ``payload``."""
    return config_from_dict(payload["config"])


def check_compatible(
    payload: dict[str, Any], config: TrainConfig, path: Path, ignore: tuple[str, ...] = ()
) -> None:
    """Refuse to resume ``config`` from ``payload`` when a field that changes the result differs.

    Fields in :data:`RESUMABLE_FIELDS` and ``ignore`` may differ.

    Raises:
        CheckpointError: naming each differing field, the checkpoint's value and this run's value.
    """
    stored = _flatten(config_to_dict(checkpoint_config(payload)))
    current = _flatten(config_to_dict(config))
    differing = [
        f"{key} = {stored.get(key)!r} in the checkpoint, {current.get(key)!r} now"
        for key in sorted(set(stored) | set(current))
        if key.split(".")[0] not in (*RESUMABLE_FIELDS, *ignore) and stored.get(key) != current.get(key)
    ]
    if differing:
        raise CheckpointError(
            f"checkpoint {path} belongs to another run: {'; '.join(differing)}. Resume with the "
            "checkpoint's options, or start a new run in another --out-dir"
        )
    if int(payload["epoch"]) > config.epochs:
        raise CheckpointError(
            f"checkpoint {path} has {payload['epoch']} epochs done, more than --epochs {config.epochs}; "
            "pass --epochs of at least that many"
        )


def build_actor_critic(payload: dict[str, Any], path: Path) -> ActorCritic:
    """The checkpoint's :class:`ActorCritic` with its trained weights, in eval mode."""
    config = checkpoint_config(payload)
    try:
        ac = ActorCritic(tuple(payload["obs_shape"]), int(payload["act_dim"]), config.net, seed=config.seed)
    except InvalidConfig as error:
        raise CheckpointError(
            f"checkpoint {path}: {error}; it is damaged: retrain or use another copy"
        ) from None
    load_state(ac, payload["model"], path)
    return ac.eval()


def load_state(module: torch.nn.Module | torch.optim.Optimizer, state: dict[str, Any], path: Path) -> None:
    """``module.load_state_dict(state)``; a key, size or shape mismatch becomes a :class:`CheckpointError`.

    Load the network before its optimisers: the network's load checks every shape.
    """
    try:
        if isinstance(module, torch.nn.Module):
            module.load_state_dict(state, strict=True)
        else:
            module.load_state_dict(state)
    except (RuntimeError, ValueError, KeyError, TypeError, AttributeError) as error:
        raise CheckpointError(
            f"checkpoint {path} does not fit this network ({error}); the network options differ from "
            "the run that wrote it: use the same --net.* options, or retrain"
        ) from error


def rng_state(sampler: torch.Generator) -> dict[str, Any]:
    """Every random state of the trainer, as values ``weights_only`` loading accepts.

    Python's and torch's global generators, and the generator that samples actions and shuffles
    minibatches. Numpy's global generator is not used (envs draw from their own ``np_random``).
    """
    return {
        "python": random.getstate(),
        "torch": torch.get_rng_state(),
        "sampler": sampler.get_state(),
    }


def restore_rng(state: dict[str, Any], sampler: torch.Generator) -> None:
    """Inverse of :func:`rng_state`."""
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    torch.set_rng_state(state["torch"])
    sampler.set_state(state["sampler"])


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested config dict to ``{"ppo.gamma": 0.99, ...}``."""
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def settings_record(config: Any) -> dict[str, str]:
    """A dataclass config as flat ``{"sim.physics.time_step": "0.001", ...}`` pairs, each value's repr.

    A file's path (the URDF's) is recorded by its name and the sha256 of its contents: where the
    checkout lies is no setting, what the file holds is.
    """
    flat = _flatten(dataclasses.asdict(config))
    return {key: _setting(value) for key, value in flat.items()}


def _setting(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return repr(value.tolist())
    if isinstance(value, Path):
        digest = hashlib.sha256(value.read_bytes()).hexdigest()[:16] if value.is_file() else "missing"
        return f"{value.name} (sha256 {digest})"
    return repr(value)


def env_record(env: Any) -> dict[str, str] | None:
    """The settings of ``env`` to keep with its policy, as :func:`settings_record`.

    They are its ``unwrapped.config``, a dataclass in ``stack.policy.env.ArmGraspEnv``; None for an
    env without one.
    """
    config = getattr(getattr(env, "unwrapped", env), "config", None)
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        return None
    return settings_record(config)


def env_differences(trained: dict[str, str] | None, now: dict[str, str] | None) -> str:
    """``"setting: trained -> now; ..."`` for the env settings that differ, the first 8 of them.

    Empty where none differs or either record is unknown.
    """
    if trained is None or now is None:
        return ""
    changes = [
        f"{key}: {trained.get(key, '(absent)')} -> {now.get(key, '(absent)')}"
        for key in sorted(trained.keys() | now.keys())
        if trained.get(key) != now.get(key)
    ]
    more = f"; and {len(changes) - 8} more" if len(changes) > 8 else ""
    return "; ".join(changes[:8]) + more


def recorded_env(payload: dict[str, Any], path: Path) -> dict[str, str] | None:
    """The checkpoint's ``env`` record; None for a checkpoint written before runs kept one.

    Raises:
        CheckpointError: the record is not a dict of strings.
    """
    record = payload.get("env")
    if record is None:
        return None
    if not isinstance(record, dict) or not all(isinstance(v, str) for v in record.values()):
        raise CheckpointError(
            f"checkpoint {path}: its env record is a {type(record).__name__}, not the settings a run of "
            "`python -m stack.policy.train` writes; the file was written by something else"
        )
    return {str(key): value for key, value in record.items()}


class Policy:
    """The trained actor as a function: one observation in, the deterministic action out.

    ``policy(obs)`` takes (4, 84, 84) uint8 and returns (3,) float32, the Gaussian's mean clipped to
    the action box [-1, 1] (what the env would apply). ``policy.batch(obs)`` does (B, 4, 84, 84).
    """

    def __init__(self, ac: ActorCritic, env: dict[str, str] | None = None) -> None:
        self.ac = ac.eval()
        self.obs_shape = ac.obs_shape
        self.env = env
        """The settings of the env it was trained in (:func:`env_record`); None where not recorded."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.batch(np.asarray(obs)[None])[0]

    def batch(self, obs: np.ndarray) -> np.ndarray:
        """Actions (B, 3) float32 in [-1, 1] for observations (B, 4, 84, 84) uint8."""
        mean = self.ac.act(torch.from_numpy(np.ascontiguousarray(obs)))
        return mean.clamp_(-1.0, 1.0).numpy().astype(np.float32)


def load_policy(path: Path) -> Policy:
    """The actor of the checkpoint at ``path`` for inference (see :class:`Policy`).

    Raises:
        CheckpointError: as :func:`load_checkpoint`, or when the weights do not fit the stored config.
    """
    path = Path(path)
    payload = load_checkpoint(path, "load")
    return Policy(build_actor_critic(payload, path), recorded_env(payload, path))
