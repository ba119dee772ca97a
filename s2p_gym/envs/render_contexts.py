"""One MuJoCo rendering context per model and process, shared by the envs that draw it.

Making a physics' rendering contexts (the OpenGL context with its offscreen buffer, and
MuJoCo's, which uploads the model's textures, the suite's large skybox among them) costs about
as much as drawing a hundred small frames. Envs of one task upload the same assets, so a
process that makes many of them (evaluations, dataset builds, vector envs) pays it once per
model: a context is lent to every physics whose model is byte-identical, and kept for the
next one when its envs close.

What a context holds depends on the model alone, not on the camera, the image size or the
scene options, so frames are the same bytes with a lent context as with a physics' own.
Contexts are per process (the key holds the pid), as a forked child cannot use its
parent's OpenGL context; dm_control frees the ones still kept when the process exits.
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections import OrderedDict

import mujoco
import numpy as np

__all__ = ["IDLE_CONTEXTS", "RenderContextLease", "model_key"]

IDLE_CONTEXTS = 8
"""Contexts no env uses that a process keeps for reuse; older ones beyond this are freed."""

_lock = threading.Lock()
_contexts: dict[tuple[int, str], object] = {}  # (pid, model key) -> dm_control Contexts
_users: dict[tuple[int, str], int] = {}
_idle: OrderedDict[tuple[int, str], None] = OrderedDict()


def model_key(physics) -> str:
    """A digest of everything MuJoCo saves of ``physics``' model (textures included)."""
    model = physics.model.ptr
    buffer = np.empty(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    return hashlib.blake2b(buffer, digest_size=16).hexdigest()


def _free(contexts) -> None:
    contexts.mujoco.free()
    contexts.gl.free()


class RenderContextLease:
    """Lends ``physics`` the process' contexts for its model (made by it if none exist yet),
    until :meth:`release`, which must come before ``physics.free()`` so that the physics
    does not free what other envs draw with.

    ``key``: :func:`model_key` of the model as the env built it, taken before any episode
    changed it (such changes touch positions and colours, which no context holds).
    """

    def __init__(self, physics, key: str) -> None:
        self._physics = physics
        self._key = (os.getpid(), key)
        with _lock:
            contexts = _contexts.get(self._key)
            if contexts is None:
                _contexts[self._key] = physics.contexts  # made by this physics, if not yet
            elif physics._contexts is None:
                physics._contexts = contexts  # dm_control reads this before making its own
            else:  # it drew with contexts of its own already: it keeps them, and frees them
                self._physics = None
                return
            _users[self._key] = _users.get(self._key, 0) + 1
            _idle.pop(self._key, None)

    def __getstate__(self) -> dict:
        # A copy (or a pickle sent to another process) holds no lease: only this one releases.
        return {"_physics": None, "_key": self._key}

    def release(self) -> None:
        """Takes the contexts back from the physics (idempotent)."""
        if self._physics is None:
            return
        self._physics._contexts = None
        self._physics = None
        with _lock:
            _users[self._key] -= 1
            if _users[self._key] == 0:
                _idle[self._key] = None
                while len(_idle) > IDLE_CONTEXTS:
                    oldest, _ = _idle.popitem(last=False)
                    del _users[oldest]
                    _free(_contexts.pop(oldest))
