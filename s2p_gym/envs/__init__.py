"""Registration of the S2P environments.

One flat list, read from the task table, with string entry points: registering imports
neither dm_control nor torch; they load when an environment is made.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from s2p_gym.rendering import ensure_gl_backend
from s2p_gym.tasks import TASKS
from s2p_gym.zoo import has_entry

# MuJoCo reads MUJOCO_GL once, when dm_control's renderer is first imported; every module
# under s2p_gym.envs imports dm_control, so the backend is chosen here, before any of them.
ensure_gl_backend()

PIXEL_ENV_ENTRY_POINT = "s2p_gym.envs.pixel_env:S2PPixelEnv"
SYNTHETIC_ENV_ID = "S2P/Synthetic-v0"
SYNTHETIC_ENTRY_POINT = "s2p_gym.envs.synthetic_env:SyntheticEnv"
SYNTHETIC_VECTOR_ENTRY_POINT = "s2p_gym.envs.synthetic_env:SyntheticVectorEnv"


def register_envs() -> None:
    """Registers every task of :data:`s2p_gym.tasks.TASKS`, the synthetic env, and the
    synthetic env of each task the zoo has models for, its own or those of its ``models_from``
    task (idempotent: a call after adding to ``S2P_GYM_ZOO_PATH`` registers the new ones).

    The synthetic env truncates its own episodes (``horizon``), so it has no TimeLimit.
    """
    if SYNTHETIC_ENV_ID not in registry:
        register(
            id=SYNTHETIC_ENV_ID,
            entry_point=SYNTHETIC_ENTRY_POINT,
            vector_entry_point=SYNTHETIC_VECTOR_ENTRY_POINT,
            disable_env_checker=False,
        )
    for spec in TASKS.values():
        if spec.env_id not in registry:
            register(
                id=spec.env_id,
                entry_point=PIXEL_ENV_ENTRY_POINT,
                kwargs={"task": spec.name},
                max_episode_steps=spec.episode_steps,
            )
        if spec.synthetic_env_id not in registry and has_entry(spec.model_task):
            register(
                id=spec.synthetic_env_id,
                entry_point=SYNTHETIC_ENTRY_POINT,
                vector_entry_point=SYNTHETIC_VECTOR_ENTRY_POINT,
                kwargs={"task": spec.name},
                disable_env_checker=False,
            )
