import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from stack.sim_dart.exceptions import GLBackendError
from stack.sim_dart.gl_context import choose_backend


def libraries(*present: str):
    return lambda name: f"lib{name}.so" if name in present else None


@pytest.mark.parametrize(
    ("environ", "present", "expected"),
    [
        ({}, ("OSMesa", "EGL"), "osmesa"),  # OSMesa first when nothing is asked for
        ({}, ("EGL",), "egl"),  # Mesa 25.1+: no OSMesa, EGL instead
        ({"PYOPENGL_PLATFORM": "egl"}, ("OSMesa", "EGL"), "egl"),
        ({"PYOPENGL_PLATFORM": "OSMesa"}, ("OSMesa", "EGL"), "osmesa"),
        ({"PYOPENGL_PLATFORM": "osmesa"}, ("EGL",), "egl"),  # asked for, missing: fall back
        ({"PYOPENGL_PLATFORM": ""}, ("OSMesa",), "osmesa"),
    ],
)
def test_backend_choice_reads_the_given_environment(environ: dict, present: tuple, expected: str) -> None:
    assert choose_backend(environ, find_library=libraries(*present)) == expected


def test_configured_backend_overrides_the_environment() -> None:
    found = libraries("OSMesa", "EGL")
    assert choose_backend({"PYOPENGL_PLATFORM": "osmesa"}, requested="egl", find_library=found) == "egl"


def test_no_backend_names_both_fixes() -> None:
    with pytest.raises(GLBackendError) as error:
        choose_backend({}, find_library=libraries())
    message = str(error.value)
    assert "libosmesa6" in message and "PYOPENGL_PLATFORM=osmesa" in message
    assert "libegl" in message and "PYOPENGL_PLATFORM=egl" in message


def test_a_windowed_platform_is_refused_with_the_headless_choices() -> None:
    with pytest.raises(GLBackendError, match="'osmesa' or 'egl'"):
        choose_backend({"PYOPENGL_PLATFORM": "glx"}, find_library=libraries("OSMesa", "EGL"))


RENDER_SCRIPT = textwrap.dedent(
    """
    import sys
    import numpy as np
    from stack.drivers.interface import JointCommand
    from stack.sim_dart.driver import SimDriver

    driver = SimDriver(seed=7)
    driver.connect()
    driver.activate()
    q = driver.read_state().positions
    driver.send(JointCommand(q + np.array([0.2, 0.1, -0.1, 0.0, 0.1, 0.3]), 0.4))
    for _ in range(20):
        driver.step()
    scene_rgb, scene_depth = driver.render("scene")
    wrist_rgb, wrist_depth = driver.render("wrist")
    np.savez(sys.argv[1], backend=driver.renderer.backend, scene_rgb=scene_rgb, scene_depth=scene_depth,
             wrist_rgb=wrist_rgb, wrist_depth=wrist_depth)
    """
)


def render_in_subprocess(platform: str, out: Path) -> dict:
    # PyOpenGL binds its platform at import, so each backend gets a fresh interpreter.
    env = os.environ | {"PYOPENGL_PLATFORM": platform}
    root = Path(__file__).resolve().parents[1]
    subprocess.run(
        [sys.executable, "-c", RENDER_SCRIPT, str(out)], env=env, cwd=root, check=True, timeout=120
    )
    with np.load(out) as data:
        return {key: data[key] for key in data.files}


def test_osmesa_and_egl_render_the_same_image(tmp_path: Path) -> None:
    osmesa = render_in_subprocess("osmesa", tmp_path / "osmesa.npz")
    egl = render_in_subprocess("egl", tmp_path / "egl.npz")
    assert str(osmesa["backend"]) == "osmesa" and str(egl["backend"]) == "egl"
    for camera in ("scene", "wrist"):
        rgb_a, rgb_b = osmesa[f"{camera}_rgb"].astype(int), egl[f"{camera}_rgb"].astype(int)
        assert rgb_a.std() > 10, "the image is blank"
        # Both run Mesa's rasteriser; allow a few edge pixels to differ on another driver.
        assert np.mean(np.abs(rgb_a - rgb_b).max(axis=-1) > 2) < 0.005
        np.testing.assert_allclose(osmesa[f"{camera}_depth"], egl[f"{camera}_depth"], atol=1e-4)
