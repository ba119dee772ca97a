import pytest

from s2p_gym.rendering import (
    HeadlessRenderingError,
    choose_gl_backend,
    ensure_gl_backend,
    scene_callback_for,
)


def loads_only(*names):
    return lambda library: library in names


def test_user_choice_and_displays_are_left_alone():
    assert choose_gl_backend({"MUJOCO_GL": "glfw"}, "linux", loads_only()) is None
    assert choose_gl_backend({"DISPLAY": ":0"}, "linux", loads_only()) is None
    assert choose_gl_backend({}, "darwin", loads_only()) is None


def test_egl_is_preferred_then_osmesa():
    assert choose_gl_backend({}, "linux", loads_only("libEGL.so.1", "libOSMesa.so")) == "egl"
    assert choose_gl_backend({}, "linux", loads_only("libOSMesa.so.8")) == "osmesa"


def test_no_backend_names_the_debian_packages():
    with pytest.raises(HeadlessRenderingError, match="libosmesa6"):
        choose_gl_backend({}, "linux", loads_only())


def test_render_quality_is_checked():
    assert scene_callback_for("suite") is None
    assert callable(scene_callback_for("fast"))
    with pytest.raises(ValueError, match="render_quality"):
        scene_callback_for("ultra")


def test_ensure_sets_backend_and_single_threaded_llvmpipe():
    environ = {"MUJOCO_GL": "egl"}
    assert ensure_gl_backend(environ) is None
    assert environ == {"MUJOCO_GL": "egl", "LP_NUM_THREADS": "0"}
    user_choice = {"MUJOCO_GL": "egl", "LP_NUM_THREADS": "4"}
    ensure_gl_backend(user_choice)
    assert user_choice["LP_NUM_THREADS"] == "4"
    glfw = {"MUJOCO_GL": "glfw"}
    ensure_gl_backend(glfw)
    assert "LP_NUM_THREADS" not in glfw
