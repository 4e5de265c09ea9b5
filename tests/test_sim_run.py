import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from stack.sim_dart import run

ROOT = Path(__file__).resolve().parents[1]


def test_help_explains_the_options() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "stack.sim_dart.run", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    for option in ("--seed", "--camera", "--size", "--randomize", "--png"):
        assert option in result.stdout


def test_local_run_grasps_and_writes_the_camera_frames(tmp_path: Path, capsys) -> None:
    png = tmp_path / "frames.png"
    assert run.main(["--local", "--seed", "2", "--size", "64", "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert "grasp succeeded" in out and "hold" in out
    frames = np.asarray(Image.open(png))
    assert frames.shape == (64, 5 * 64, 3)
    # The frames differ: the arm moved between the phases.
    assert np.mean(np.any(frames[:, :64] != frames[:, -64:], axis=-1)) > 0.005


def test_wrist_camera_and_randomisation_run_too(tmp_path: Path) -> None:
    png = tmp_path / "wrist.png"
    assert run.main(["--local", "--seed", "3", "--camera", "wrist", "--randomize", "--png", str(png)]) == 0
    assert Image.open(png).size == (5 * 84, 84)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--size", "0"], "--size: the image size [px] must be at least 1, got 0"),
        (["--size", "big"], "--size: the image size [px] must be an integer"),
        (["--seed", "-1"], "--seed: the seed must be at least 0, got -1"),
        (["--seed", "1.5"], "--seed: the seed must be an integer"),
    ],
)
def test_bad_seed_and_size_are_usage_errors(argv: list[str], message: str, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        run.parse_args(["--local", *argv])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err
