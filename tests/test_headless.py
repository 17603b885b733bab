"""Headless rendering defaults: MUJOCO_GL set by the package before MuJoCo is imported."""

import os
import subprocess
import sys

from dipole_trl.headless import configure_rendering


def test_mujoco_gl_defaults_to_egl_before_mujoco_is_imported():
    # a server with no display and no MUJOCO_GL: MuJoCo alone would try GLFW and fail
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    code = (
        "import os, dipole_trl.envs, mujoco\n"
        "from mujoco.rendering.classic import gl_context\n"
        "model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\".1\"/>"
        "</worldbody></mujoco>')\n"
        "pixels = mujoco.Renderer(model, 16, 16).render()\n"
        "print(os.environ['MUJOCO_GL'], gl_context._MUJOCO_GL, pixels.shape)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split()[:2] == ["egl", "egl"] and "(16, 16, 3)" in proc.stdout


def test_a_chosen_backend_and_device_are_kept():
    env = {"MUJOCO_GL": "osmesa", "LOCAL_RANK": "1", "LOCAL_WORLD_SIZE": "2"}
    assert configure_rendering(env, cuda_devices=2) == {} and env["MUJOCO_GL"] == "osmesa"
    env = {"LOCAL_RANK": "1", "LOCAL_WORLD_SIZE": "2", "MUJOCO_EGL_DEVICE_ID": "0"}
    assert configure_rendering(env, cuda_devices=2) == {"MUJOCO_GL": "egl"}
    assert env["MUJOCO_EGL_DEVICE_ID"] == "0"


def test_each_local_rank_renders_on_its_own_gpu():
    for rank in range(4):
        env = {"LOCAL_RANK": str(rank), "LOCAL_WORLD_SIZE": "4"}
        configure_rendering(env, cuda_devices=4)
        assert env["MUJOCO_EGL_DEVICE_ID"] == str(rank)
    # one GPU or a CPU machine (gloo ranks): no device id, MuJoCo's default display
    for gpus in (0, 1):
        env = {"LOCAL_RANK": "1", "LOCAL_WORLD_SIZE": "2"}
        configure_rendering(env, cuda_devices=gpus)
        assert "MUJOCO_EGL_DEVICE_ID" not in env
    env = {}
    configure_rendering(env, cuda_devices=4)  # no DDP: nothing but the backend
    assert env == {"MUJOCO_GL": "egl"}
