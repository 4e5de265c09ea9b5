import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import get_args

import numpy as np
import point_env
import pytest
import torch
from cli_helpers import ROOT, run_module

from stack.policy.checkpoint import load_checkpoint, load_policy, save_checkpoint, settings_record
from stack.policy.config import PRESETS, PPOConfig, PresetName, TrainConfig
from stack.policy.exceptions import CheckpointError, InvalidConfig, PolicyError
from stack.policy.networks import OBS_SHAPE
from stack.policy.ppo import dtype_name, update_dtype
from stack.policy.train import LOG_FIELDS, TIME_FIELDS, Trainer, main, parse_args, train

ENV = "point_env:PointTarget-v0"
KILLABLE = "point_env:PointTargetKilled-v0"


def _config(out: Path, **kwargs) -> TrainConfig:
    base = TrainConfig(
        env_id=ENV,
        reward_mode="dense",
        epochs=1,
        steps_per_epoch=64,
        out_dir=out,
        progress=False,
        tensorboard=False,
        ppo=PPOConfig(train_pi_iters=5, train_v_iters=5),
    )
    return dataclasses.replace(base, **kwargs)


def _cli(*args: str, env: dict[str, str] | None = None, timeout: float = 240) -> subprocess.CompletedProcess:
    return run_module("stack.policy.train", *args, env=env, timeout=timeout)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A finished one-epoch run; tests copy its checkpoint before damaging it."""
    out = tmp_path_factory.mktemp("trained")
    train(_config(out))
    return out


def test_paper_preset_is_the_papers_schedule():
    config = PRESETS["paper"]
    assert (config.epochs, config.steps_per_epoch) == (50, 4000)
    assert dataclasses.asdict(config.ppo) == {
        "gamma": 0.99,
        "lam": 0.97,
        "clip_ratio": 0.2,
        "target_kl": 0.01,
        "pi_lr": 1e-3,
        "vf_lr": 1e-3,
        "train_pi_iters": 80,
        "train_v_iters": 80,
        "minibatch_size": None,
        "precision": "auto",  # the number format, not a hyperparameter of the paper
    }
    assert not config.net.shared_trunk
    assert config == TrainConfig()
    assert set(PRESETS) == set(get_args(PresetName))


def test_cli_options_and_presets_parse():
    config = parse_args(
        ["--preset", "minibatch", "--seed", "3", "--num-envs", "2", "--reward-mode", "sparse"]
    )
    assert config.preset == "minibatch"
    assert config.ppo == PRESETS["minibatch"].ppo
    assert (config.seed, config.num_envs, config.reward_mode) == (3, 2, "sparse")
    config = parse_args(["--ppo.target-kl", "0.02", "--net.shared-trunk", "--obs-mode", "gray4"])
    assert config.preset == "paper"
    assert (config.ppo.target_kl, config.ppo.train_pi_iters, config.net.shared_trunk) == (0.02, 80, True)
    assert config.obs_mode == "gray4"


def test_help_explains_the_options():
    result = _cli("--help", timeout=60)
    assert result.returncode == 0
    for option in (
        "--reward-mode",
        "--obs-mode",
        "--seed",
        "--epochs",
        "--steps-per-epoch",
        "--num-envs",
        "--out-dir",
        "--preset",
        "--resume",
        "--ppo.target-kl",
        "--net.shared-trunk",
    ):
        assert option in result.stdout, option


def test_inconsistent_options_are_refused():
    with pytest.raises(InvalidConfig, match="multiple of num_envs"):
        TrainConfig(steps_per_epoch=4001, num_envs=2)
    with pytest.raises(InvalidConfig, match="unknown preset"):
        parse_args(["--preset", "fast"])


def test_a_short_cli_run_writes_checkpoint_log_tensorboard_and_plot(tmp_path):
    out = tmp_path / "run"
    result = _cli(
        "--env-id", ENV, "--reward-mode", "dense", "--epochs", "2", "--steps-per-epoch", "160",
        "--out-dir", str(out), "--ppo.train-pi-iters", "10", "--ppo.train-v-iters", "10",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "trained 2 epochs" in result.stdout
    assert f"updates in {dtype_name(update_dtype('auto'))} (this CPU " in result.stderr
    assert "ret=" in result.stderr and "success=" in result.stderr and "sps=" in result.stderr

    with open(out / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert list(rows[0]) == list(LOG_FIELDS)
    assert int(rows[1]["env_steps"]) == 320
    assert int(rows[0]["episodes"]) > 0
    assert 0.0 <= float(rows[0]["success_rate"]) <= 1.0

    events = list((out / "tb").glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0
    assert (out / "reward_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    payload = load_checkpoint(out / "checkpoint.pt")
    assert payload["epoch"] == 2
    assert len(payload["log_rows"]) == 2


def _comparable(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in TIME_FIELDS} for row in rows]


def test_resume_after_a_kill_gives_the_same_result_as_an_unbroken_run(tmp_path):
    steps = 128
    options = [
        "--env-id", KILLABLE, "--reward-mode", "dense", "--epochs", "3", "--steps-per-epoch", str(steps),
        "--ppo.train-pi-iters", "10", "--ppo.train-v-iters", "10", "--no-progress", "--no-tensorboard",
        "--seed", "5",
    ]  # fmt: skip
    broken = tmp_path / "broken"
    # The env kills the whole training process with SIGKILL in the middle of the third epoch.
    killed = _cli(
        *options, "--out-dir", str(broken), env={point_env.KILL_ENV_VAR: str(2 * steps + steps // 2)}
    )
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert load_checkpoint(broken / "checkpoint.pt")["epoch"] == 2
    assert not list(broken.glob(".*tmp*"))

    resumed = _cli(*options, "--out-dir", str(broken), "--resume")
    assert resumed.returncode == 0, resumed.stderr

    # The reference runs in a fresh process too, free of the global torch state of other tests.
    unbroken = tmp_path / "unbroken"
    finished = _cli(*options, "--out-dir", str(unbroken))
    assert finished.returncode == 0, finished.stderr

    a = load_checkpoint(broken / "checkpoint.pt")
    b = load_checkpoint(unbroken / "checkpoint.pt")
    assert a["epoch"] == b["epoch"] == 3
    for key, value in b["model"].items():
        assert torch.equal(a["model"][key], value), key
    for name in ("pi_optimizer", "v_optimizer"):
        for index, state in b[name]["state"].items():
            assert torch.equal(a[name]["state"][index]["exp_avg_sq"], state["exp_avg_sq"])
    assert torch.equal(a["rng"]["sampler"], b["rng"]["sampler"])
    assert _comparable(a["log_rows"]) == _comparable(b["log_rows"])
    with open(broken / "progress.csv") as file:
        assert [int(r["epoch"]) for r in csv.DictReader(file)] == [1, 2, 3]


def test_resume_continues_to_more_epochs_in_process(tmp_path):
    first = train(_config(tmp_path, epochs=1))
    more = train(_config(tmp_path, epochs=2, resume=True))
    assert [r["epoch"] for r in more.rows] == [1, 2]
    assert _comparable(more.rows[:1]) == _comparable(first.rows)


def test_vector_envs_train_reproducibly(tmp_path):
    results = [train(_config(tmp_path / str(i), num_envs=2, steps_per_epoch=100)) for i in range(2)]
    assert results[0].rows[0]["episodes"] > 0
    assert _comparable(results[0].rows) == _comparable(results[1].rows)
    for p, q in zip(results[0].ac.parameters(), results[1].ac.parameters(), strict=True):
        assert torch.equal(p, q)


def test_a_mismatched_resume_is_refused_naming_the_fields(trained, tmp_path, capsys):
    with pytest.raises(CheckpointError, match=r"seed = 0 in the checkpoint, 1 now"):
        train(_config(trained, resume=True, seed=1, epochs=2))
    with pytest.raises(CheckpointError, match=r"net.channels"):
        train(
            _config(
                trained, resume=True, epochs=2, net=dataclasses.replace(TrainConfig().net, channels=(4, 8, 8))
            )
        )
    status = main(["--env-id", ENV, "--out-dir", str(trained), "--resume", "--seed", "2", "--no-progress"])
    assert status == 2
    assert "belongs to another run" in capsys.readouterr().err


def test_a_checkpoint_from_before_the_precision_option_resumes_as_float32(trained, tmp_path):
    out = tmp_path / "old"
    out.mkdir()
    payload = load_checkpoint(trained / "checkpoint.pt")
    del payload["config"]["ppo"]["precision"]
    save_checkpoint(out / "checkpoint.pt", payload)
    bfloat16, float32 = (
        PPOConfig(train_pi_iters=5, train_v_iters=5, precision=p) for p in ("bfloat16", "float32")
    )
    with pytest.raises(CheckpointError, match=r"ppo.precision = 'float32' in the checkpoint, 'bfloat16' now"):
        train(_config(out, resume=True, epochs=2, ppo=bfloat16))
    assert len(train(_config(out, resume=True, epochs=2, ppo=float32)).rows) == 2


def _other(dtype: torch.dtype) -> str:
    return "float32" if dtype == torch.bfloat16 else "bfloat16"


def test_a_run_records_its_update_format_and_a_resumed_auto_run_keeps_it(trained, tmp_path):
    here = update_dtype("auto")  # bf16 on some CPUs, float32 on others
    assert load_checkpoint(trained / "checkpoint.pt")["update_dtype"] == dtype_name(here)
    assert json.loads((trained / "config.json").read_text())["update_dtype"] == dtype_name(here)
    # As if the run had begun on a CPU where auto means the other format.
    out = tmp_path / "moved"
    out.mkdir()
    payload = load_checkpoint(trained / "checkpoint.pt")
    payload["update_dtype"] = _other(here)
    save_checkpoint(out / "checkpoint.pt", payload)
    trainer = Trainer(_config(out, resume=True, epochs=2))
    assert dtype_name(trainer.ppo.dtype) == _other(here)
    described = trainer.describe()
    assert f"updates in {_other(here)} (as the checkpoint's run began" in described
    assert ("emulated here" in described) == (_other(here) == "bfloat16")
    trainer.run()
    assert load_checkpoint(out / "checkpoint.pt")["update_dtype"] == _other(here)
    # Without the record (an older checkpoint) auto means what it means here.
    del payload["update_dtype"]
    save_checkpoint(out / "checkpoint.pt", payload)
    assert Trainer(_config(out, resume=True, epochs=2)).ppo.dtype == here


def test_a_checkpoint_with_an_unknown_update_format_is_refused(trained, tmp_path):
    payload = load_checkpoint(trained / "checkpoint.pt")
    payload["update_dtype"] = "float16"
    save_checkpoint(tmp_path / "checkpoint.pt", payload)
    with pytest.raises(CheckpointError, match="records updates in 'float16'"):
        train(_config(tmp_path, resume=True, epochs=2))


def test_starting_over_an_existing_run_or_resuming_nothing_is_refused(trained, tmp_path):
    with pytest.raises(PolicyError, match="--resume"):
        train(_config(trained))
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        train(_config(tmp_path / "empty", resume=True))


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]), "cannot be read"),
        (lambda p: p.write_bytes(b"not a checkpoint at all"), "cannot be read"),
        (lambda p: torch.save({"format": "something else"}, p), "not a PPO checkpoint"),
        (lambda p: torch.save({**torch.load(p), "version": 99}, p), "format version 99"),
        (lambda p: torch.save({k: v for k, v in torch.load(p).items() if k != "model"}, p), "lacks"),
        (lambda p: torch.save({**torch.load(p), "model": None}, p), r"value in model \(NoneType\)"),
        (lambda p: torch.save({**torch.load(p), "epoch": "x"}, p), r"epoch \(str\)"),
        (lambda p: torch.save({**torch.load(p), "log_rows": None}, p), r"log_rows \(NoneType\)"),
        (lambda p: torch.save({**torch.load(p), "rng": {}}, p), r"rng \(keys \[\], expected"),
    ],
)
def test_a_corrupt_checkpoint_is_refused_with_the_file_and_the_fix(trained, tmp_path, damage, message):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes((trained / "checkpoint.pt").read_bytes())
    damage(path)
    with pytest.raises(CheckpointError, match=message) as error:
        load_checkpoint(path)
    assert str(path) in str(error.value)
    # One line, and not torch's advice to load with weights_only=False (which runs the file's code).
    assert "\n" not in str(error.value) and "weights_only" not in str(error.value)
    with pytest.raises(CheckpointError):
        load_policy(path)


def test_a_checkpoints_error_names_the_fix_of_its_use(trained, tmp_path):
    """Resuming, warm-starting and loading a policy each get their own advice."""
    missing = tmp_path / "none.pt"
    with pytest.raises(CheckpointError, match="without --resume"):
        load_checkpoint(missing)
    with pytest.raises(CheckpointError, match="path given to --init-from"):
        train(_config(tmp_path / "warm", init_from=missing))
    with pytest.raises(CheckpointError, match="path given to --checkpoint"):
        load_policy(missing)
    damaged = tmp_path / "damaged.pt"
    damaged.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError) as error:
        load_policy(damaged)
    assert "--checkpoint of an intact run" in str(error.value) and "--resume" not in str(error.value)


def test_a_checkpoint_whose_network_does_not_fit_its_images_is_refused(trained, tmp_path):
    payload = load_checkpoint(trained / "checkpoint.pt")
    payload["obs_shape"] = [4, 8, 8]
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, payload)
    with pytest.raises(CheckpointError, match="leave nothing of a 8x8 image"):
        load_policy(path)


def test_weights_that_do_not_fit_the_stored_network_are_refused(trained, tmp_path):
    payload = load_checkpoint(trained / "checkpoint.pt")
    payload["config"]["net"]["channels"] = [16, 16, 16]
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, payload)
    with pytest.raises(CheckpointError, match="does not fit this network"):
        load_policy(path)


def test_save_refuses_an_incomplete_payload(tmp_path):
    with pytest.raises(CheckpointError, match="lacks"):
        save_checkpoint(tmp_path / "c.pt", {"format": "stack.policy.ppo"})
    assert not (tmp_path / "c.pt").exists()


def test_load_policy_gives_the_deterministic_clipped_mean(trained):
    policy = load_policy(trained / "checkpoint.pt")
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, size=(5, *OBS_SHAPE), dtype=np.uint8)
    action = policy(obs[0])
    assert action.shape == (3,) and action.dtype == np.float32
    assert np.all(np.abs(action) <= 1.0)
    np.testing.assert_array_equal(policy(obs[0]), action)
    mean = policy.ac.act(torch.from_numpy(obs)).clamp(-1, 1).numpy()
    np.testing.assert_allclose(policy.batch(obs), mean, rtol=1e-6, atol=1e-7)


def test_an_env_with_other_spaces_is_refused(tmp_path):
    with pytest.raises(PolicyError, match=r"Box\(-1, 1, \(3,\)\) actions"):
        train(
            _config(tmp_path, env_id="CartPole-v1"),
            make_env=lambda: __import__("gymnasium").make("CartPole-v1"),
        )


@pytest.mark.parametrize(
    "changes",
    [
        {"net": dataclasses.replace(TrainConfig().net, shared_trunk=True)},
        {"preset": "minibatch", "ppo": dataclasses.replace(PRESETS["minibatch"].ppo, minibatch_size=32)},
    ],
    ids=["shared-trunk", "minibatch"],
)
def test_other_options_train_and_load(tmp_path, changes):
    result = train(_config(tmp_path, steps_per_epoch=128, **changes))
    row = result.rows[0]
    if "preset" in changes:
        # 10 passes of 4 minibatches each; the policy's may stop early on KL.
        assert row["v_steps"] == 40
        assert 1 <= row["pi_steps"] <= 40
        assert row["pi_steps"] == 40 or row["stopped_early"]
    policy = load_policy(tmp_path / "checkpoint.pt")
    assert policy.ac.cfg == result.ac.cfg
    assert policy(np.zeros(OBS_SHAPE, np.uint8)).shape == (3,)


def test_a_warm_start_begins_from_the_checkpoints_networks(trained, tmp_path):
    source = load_checkpoint(trained / "checkpoint.pt")
    warm = _config(tmp_path / "warm", init_from=trained / "checkpoint.pt", epochs=1, reward_mode="sparse")
    from stack.policy.train import Trainer

    trainer = Trainer(warm)
    for name, value in trainer.ac.state_dict().items():
        torch.testing.assert_close(value, source["model"][name], rtol=0, atol=0)
    assert trainer.start_epoch == 0 and trainer.rows == []
    result = trainer.run()
    payload = load_checkpoint(result.checkpoint)
    assert payload["epoch"] == 1
    assert payload["config"]["init_from"] == str(trained / "checkpoint.pt")
    # Another network shape is refused, naming the option.
    other = _config(tmp_path / "other", init_from=trained / "checkpoint.pt")
    other = dataclasses.replace(other, net=dataclasses.replace(other.net, hidden=32))
    with pytest.raises(CheckpointError, match="--init-from"):
        Trainer(other)


HOLD_LOCK = """
import os, sys, time
from pathlib import Path
from stack.policy.train import _only_writer
with _only_writer(Path(sys.argv[1])):
    if os.fork() == 0:  # as an env worker: it lives on, and must not keep the lock
        time.sleep(60)
        os._exit(0)
    print("locked", flush=True)
    time.sleep(60 if sys.argv[2] == "hold" else 0.5)
    os._exit(0)  # killed: no clean exit
"""


@pytest.mark.parametrize("holder", ["running", "killed-with-a-worker-alive"])
def test_a_second_trainer_on_the_same_folder_is_refused_while_the_first_runs(tmp_path, holder):
    out = tmp_path / "run"
    out.mkdir()
    hold = "hold" if holder == "running" else "die"
    other = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(out), hold], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    try:
        assert other.stdout is not None and other.stdout.readline().strip() == "locked"
        if holder == "running":
            with pytest.raises(PolicyError, match="another training run is writing to"):
                train(_config(out))
            assert not (out / "progress.csv").exists()
        else:
            other.wait(timeout=30)
            train(_config(out))  # its worker still runs, but the lock went with it
            assert (out / "checkpoint.pt").exists()
    finally:
        other.kill()
        subprocess.run(["pkill", "-f", str(out)], check=False)


def test_a_fresh_start_drops_the_tensorboard_points_of_a_run_killed_before_its_first_checkpoint(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "run"
    train(_config(out, tensorboard=True))
    (out / "checkpoint.pt").unlink()  # killed after the epoch's log, before its checkpoint
    train(_config(out, tensorboard=True, epochs=2))
    accumulator = EventAccumulator(str(out / "tb"))  # as TensorBoard reads the folder
    accumulator.Reload()
    assert [event.step for event in accumulator.Scalars("train/loss_v")] == [1, 2]


def test_ctrl_c_says_where_the_run_is_and_how_to_continue_it(tmp_path):
    out = tmp_path / "run"
    options = ["--env-id", ENV, "--reward-mode", "dense", "--epochs", "500", "--steps-per-epoch", "64"]
    options += ["--ppo.train-pi-iters", "2", "--ppo.train-v-iters", "2", "--no-tensorboard"]
    options += ["--out-dir", str(out)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), str(ROOT)])}
    command = [sys.executable, "-m", "stack.policy.train", *options]
    run = subprocess.Popen(command, cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "checkpoint.pt").exists():
            assert time.monotonic() < deadline and run.poll() is None, "no epoch was trained"
            time.sleep(0.1)
        run.send_signal(signal.SIGINT)
        _, err = run.communicate(timeout=60)
    finally:
        run.kill()
    assert run.returncode == 130
    assert "interrupted; epoch " in err and "the same command with --resume continues it" in err
    assert "Traceback" not in err


@dataclasses.dataclass(frozen=True)
class PointSettings:
    step: float = point_env.STEP
    reach: float = point_env.REACH


class SettingsPointEnv(point_env.PointTargetEnv):
    """The point env with settings of its own in ``config``, where env_record reads the task env's."""

    def __init__(self, settings: PointSettings) -> None:
        super().__init__(reward_mode="dense")
        self.config = settings


def _point_env_with(settings: PointSettings):
    return lambda: SettingsPointEnv(settings)


def test_a_run_keeps_its_envs_settings_and_will_not_resume_in_other_ones(tmp_path):
    train(_config(tmp_path), make_env=_point_env_with(PointSettings()))
    assert load_checkpoint(tmp_path / "checkpoint.pt")["env"] == {"step": "0.25", "reach": "0.2"}
    with pytest.raises(CheckpointError, match=r"other settings \(step: 0.25 -> 0.3\).*--init-from"):
        train(_config(tmp_path, epochs=2, resume=True), make_env=_point_env_with(PointSettings(step=0.3)))
    assert load_checkpoint(tmp_path / "checkpoint.pt")["epoch"] == 1
    resumed = train(_config(tmp_path, epochs=2, resume=True), make_env=_point_env_with(PointSettings()))
    assert [r["epoch"] for r in resumed.rows] == [1, 2]
    # A run without settings to keep (the point env has none) records none and checks none.
    plain = tmp_path / "plain"
    train(_config(plain))
    assert load_checkpoint(plain / "checkpoint.pt")["env"] is None
    train(_config(plain, epochs=2, resume=True), make_env=_point_env_with(PointSettings()))


@dataclasses.dataclass(frozen=True)
class FileSettings:
    model: Path


def test_a_files_setting_is_its_contents_not_where_the_checkout_lies(tmp_path):
    here, there = tmp_path / "a" / "arm.urdf", tmp_path / "b" / "arm.urdf"
    for path in (here, there):
        path.parent.mkdir()
        path.write_text("<robot/>")
    assert settings_record(FileSettings(here)) == settings_record(FileSettings(there))
    there.write_text("<robot name='other'/>")
    assert settings_record(FileSettings(here)) != settings_record(FileSettings(there))
