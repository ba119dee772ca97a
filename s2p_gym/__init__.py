"""s2p-gym: S2P (State-to-Pixel) data augmentation for pixel-based offline RL.

``import s2p_gym`` registers the ``S2P/...`` Gymnasium ids and lets Minari load the ``s2p/``
datasets without a version suffix, and imports nothing heavier: dm_control loads when an
environment is made, torch only with the models.
"""

from __future__ import annotations

from s2p_gym.data.minari_ids import install_versionless_ids
from s2p_gym.envs import register_envs
from s2p_gym.first_load import build_on_first_load, warn_if_other_zoo_models
from s2p_gym.tasks import TASKS, TaskSpec, get_task, normalized_score

__version__ = "0.1.0"
__all__ = ["TASKS", "TaskSpec", "get_task", "normalized_score", "register_envs", "__version__"]

register_envs()
# minari.load_dataset("s2p/walker-walk-mixed") resolves to the newest local version, and
# download=True builds a missing one.
install_versionless_ids(build_on_first_load, warn_if_other_zoo_models)
