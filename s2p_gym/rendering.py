"""Headless OpenGL selection and the render settings of the pixel environments.

MuJoCo picks its OpenGL backend once, from ``MUJOCO_GL``, when dm_control's renderer is first
imported. On a machine without a display the default (GLFW) fails, so before dm_control is
imported we choose a headless backend: EGL when its library loads (hardware or Mesa software
rendering), then OSMesa, and otherwise raise an error that names the Debian packages to install.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Callable, Mapping, MutableMapping

__all__ = [
    "HeadlessRenderingError",
    "RENDER_QUALITIES",
    "choose_gl_backend",
    "ensure_gl_backend",
    "scene_callback_for",
]

# Shared libraries each headless backend needs, and the Debian packages that ship them.
_BACKEND_LIBRARIES: dict[str, tuple[str, ...]] = {
    "egl": ("libEGL.so.1", "libEGL.so"),
    "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"),
}
_LLVMPIPE_THREADS = "LP_NUM_THREADS"
_DEBIAN_PACKAGES = "libegl1 libgl1-mesa-dri (for EGL) or libosmesa6 (for OSMesa)"

# "fast" turns off the two passes that dominate software rendering: the shadow map (the suite
# asks for a 2048x2048 one) and the planar floor reflection. The checkerboard floor, the skybox
# and the bodies are drawn as the suite draws them (speeds: docs/results/throughput.md).
RENDER_QUALITIES = ("fast", "suite")


class HeadlessRenderingError(RuntimeError):
    """No OpenGL backend could render on this machine."""


def _library_loads(name: str) -> bool:
    try:
        ctypes.CDLL(name)
    except OSError:
        return False
    return True


def choose_gl_backend(
    environ: Mapping[str, str],
    platform: str = sys.platform,
    library_loads: Callable[[str], bool] = _library_loads,
) -> str | None:
    """Returns the ``MUJOCO_GL`` value to set, or ``None`` to leave the environment as it is.

    A user's own ``MUJOCO_GL`` always wins; so does a display (GLFW then works), and macOS and
    Windows, where MuJoCo's defaults render without a display.

    Raises:
        HeadlessRenderingError: on a display-less Linux machine with neither EGL nor OSMesa.
    """
    if environ.get("MUJOCO_GL"):
        return None
    if not platform.startswith("linux"):
        return None
    if environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"):
        return None
    for backend, libraries in _BACKEND_LIBRARIES.items():
        if any(library_loads(library) for library in libraries):
            return backend
    raise HeadlessRenderingError(
        "No display and no headless OpenGL library was found, so MuJoCo cannot render. "
        f"Install Debian's {_DEBIAN_PACKAGES} (apt-get install ...), or set MUJOCO_GL yourself."
    )


def ensure_gl_backend(environ: MutableMapping[str, str] = os.environ) -> str | None:
    """Sets ``MUJOCO_GL`` (and PyOpenGL's platform) for headless rendering when needed.

    Must run before dm_control's renderer is imported: ``s2p_gym.envs`` calls it on import.
    Returns the backend chosen, or ``None`` when the environment was left unchanged. Finding
    no backend is not an error here (state-only envs need none); the first render then fails
    with :func:`render_failure_message`, which names the packages to install.
    """
    try:
        backend = choose_gl_backend(environ)
    except HeadlessRenderingError:
        return None
    if backend is not None:
        environ["MUJOCO_GL"] = backend
        environ.setdefault("PYOPENGL_PLATFORM", backend)
    if environ.get("MUJOCO_GL") in _BACKEND_LIBRARIES:
        # Mesa's llvmpipe renders on worker threads that a fork() does not copy, so a
        # process forked after its first frame (AsyncVectorEnv's default) would hang at its
        # first render. Rendering on the calling thread makes forking safe and costs nothing
        # measurable at these frame sizes. No effect on GPU drivers.
        environ.setdefault(_LLVMPIPE_THREADS, "0")
    return backend


def render_failure_message(error: Exception) -> str:
    """The message raised when MuJoCo fails to create a rendering context."""
    backend = os.environ.get("MUJOCO_GL", "<unset>")
    return (
        f"MuJoCo could not render with MUJOCO_GL={backend} ({type(error).__name__}: {error}). "
        f"On a headless Debian machine install {_DEBIAN_PACKAGES}; "
        "MUJOCO_GL=egl or MUJOCO_GL=osmesa choose the backend explicitly."
    )


def scene_callback_for(quality: str) -> Callable | None:
    """Returns the dm_control ``scene_callback`` implementing a render quality.

    Raises:
        ValueError: for a quality outside :data:`RENDER_QUALITIES`.
    """
    if quality not in RENDER_QUALITIES:
        raise ValueError(f"render_quality must be one of {RENDER_QUALITIES}, got {quality!r}.")
    if quality == "suite":
        return None
    return _fast_scene


def _fast_scene(physics, scene) -> None:
    import mujoco

    scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
