"""One MuJoCo rendering context per model and process, shared by the envs that draw it.

Making a physics' rendering contexts (the OpenGL context with its offscreen buffer, and
MuJoCo's, which uploads the model's textures, the suite's large skybox among them) is the
largest fixed cost of an env's first frame (docs/design.md, "One rendering context per model").
Envs of one task upload the same assets, so a process that makes many of them (evaluations,
dataset builds, vector envs) pays it once per model: a context is lent to every physics whose
model is byte-identical, and kept for the next one when its envs close.

What a context holds is made from the model's assets and its offscreen size, not from the
camera, the image size or the scene options, so frames are the same bytes with a lent context
as with a physics' own. Two things are shared with it, and so are not private to an env: what
``mjr_upload*`` writes into it (no task of the table uploads anything after the env is made),
and its lock, so envs of one model draw one at a time within a thread's context.

- **Threads:** contexts are lent on the main thread only. An OpenGL context stays current on
  the thread that drew with it (EGL then refuses it to any other, to draw or to be freed), so
  an env drawing on another thread makes and frees its own contexts.
- **Fork:** a child forgets its parent's contexts (they are kept alive, never freed, as a
  child cannot use its parent's OpenGL context) and makes its own.
- **Exit:** dm_control frees the contexts still kept when the process exits.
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

Key = tuple[str, int, int]
"""(model key, offscreen width, offscreen height)."""

_lock = threading.Lock()
_contexts: dict[Key, object] = {}  # -> dm_control Contexts
_users: dict[Key, int] = {}
_idle: OrderedDict[Key, None] = OrderedDict()
_inherited: list[object] = []  # a forked child's copies of its parent's contexts


def _forget_parent_contexts() -> None:
    global _lock
    # Dropping them would run dm_control's finaliser on the parent's GL handles (or wait on a
    # render thread the child does not have): they stay referenced, unused.
    _inherited.extend(_contexts.values())
    _contexts.clear()
    _users.clear()
    _idle.clear()
    _lock = threading.Lock()  # the parent may have held it while forking


os.register_at_fork(after_in_child=_forget_parent_contexts)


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
    """Lends ``physics`` the contexts of its model (made by it if none exist yet) until
    :meth:`release`, which must come before ``physics.free()`` so that the physics does not
    free what other envs draw with.

    ``key``: :func:`model_key` of the model as the env built it, taken before an episode
    changed it (reacher moves its target at reset: positions and colours, which no context
    holds). The offscreen size is read now, so a model whose buffer was enlarged since gets
    a context of that size.
    """

    def __init__(self, physics, key: str) -> None:
        size = physics.model.vis.global_
        self._physics = physics
        self._key: Key = (key, int(size.offwidth), int(size.offheight))
        if threading.current_thread() is not threading.main_thread():
            self._physics = None  # lends nothing: the physics makes and frees its own
            return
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

    @property
    def active(self) -> bool:
        """Whether this lease still lends a context (False once released, or for a copy)."""
        return self._physics is not None

    def release(self) -> None:
        """Takes the contexts back from the physics (idempotent)."""
        if self._physics is None:
            return
        self._physics._contexts = None
        self._physics = None
        is_main_thread = threading.current_thread() is threading.main_thread()
        with _lock:
            _users[self._key] -= 1
            if _users[self._key] == 0:
                _idle[self._key] = None
                # Only the main thread can free them (see the module docstring).
                while len(_idle) > IDLE_CONTEXTS and is_main_thread:
                    oldest, _ = _idle.popitem(last=False)
                    del _users[oldest]
                    _free(_contexts.pop(oldest))
