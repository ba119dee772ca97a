"""The task table: the one source of truth for every S2P task.

Each row is what the paper's appendix (Table 8 of the S2P paper) and the DeepMind Control Suite
say about one task. Environments, datasets and scoring all read this table; nothing else in
the package repeats these numbers.

Importing this module is cheap: it imports neither dm_control nor torch.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

__all__ = ["TaskSpec", "TASKS", "get_task", "task_for_env_id", "normalized_score"]


@dataclass(frozen=True)
class TaskSpec:
    """One S2P task.

    Attributes:
        name: Our task id, ``<domain>-<task>`` in kebab case (``"cheetah-run"``).
        env_id: The Gymnasium id registered for the real pixel environment.
        domain: dm_control suite domain (``"cheetah"``).
        task: dm_control suite task (``"run"``); for tasks the suite lacks, see ``loader``.
        action_repeat: Physics control steps per policy step (rewards are summed over them).
        episode_steps: Policy steps per episode (the dm_control time limit over the repeat).
        state_layout: The dm_control observation keys and their sizes, in the order the suite
            emits them; the flat state vector concatenates them in this order.
        camera_id: The MuJoCo camera the pixels are rendered from.
        expert_score: Episode return of the expert behaviour policy (paper), or ``None``.
        random_score: Episode return of uniform random actions (paper), or ``None``.
        scene_fields: Model fields the task randomises at reset that the physics state does
            not hold, as ``(model attribute, element name, column)``; they travel beside the
            physics state so that a frame can be rendered again later.
        loader: ``"module:function"`` building the dm_control environment when the suite has
            no such task (cheetah-jump); ``None`` loads ``suite.load(domain, task)``.
        zero_shot: True for the tasks that have no dataset of their own in the paper.
        uncertainty_penalty: lambda of the penalised synthetic reward ``r - lambda * u``
            (paper, appendix B: 2, finger-spin 1).
        models_from: The task whose pretrained models serve this one, for a task with the same
            physics and observation but another reward (cheetah-jump: cheetah-run's); ``None``:
            its own.
        state_reward: ``"module:function"`` computing the reward from imagined states,
            ``f(next_states, initial_states) -> rewards``, where the models were trained on
            another task's rewards (``models_from``); ``None``: the dynamics model predicts it.
        next_state_reward: ``"module:function"`` of the same form, the task's own reward
            where the observed state decides it, for ``augment --reward next-state``
            (:mod:`s2p_gym.envs.next_state_rewards`); ``None``: not available.
        unbounded_angles: Places in the flat state of hinge angles without a joint range
            (reacher's shoulder, cheetah's torso pitch): they wind past a full turn, which a
            frame shows only modulo the turn, so a model reading the state from pixels
            predicts their sine and cosine (``train state-encoder --periodic-angles``).
    """

    name: str
    env_id: str
    domain: str
    task: str
    action_repeat: int
    episode_steps: int
    state_layout: tuple[tuple[str, int], ...]
    camera_id: int = 0
    expert_score: float | None = None
    random_score: float | None = None
    scene_fields: tuple[tuple[str, str, str], ...] = ()
    loader: str | None = None
    zero_shot: bool = False
    uncertainty_penalty: float = 2.0
    models_from: str | None = None
    state_reward: str | None = None
    next_state_reward: str | None = None
    unbounded_angles: tuple[int, ...] = ()

    @property
    def state_dim(self) -> int:
        """Size of the flat state vector."""
        return sum(size for _, size in self.state_layout)

    @property
    def synthetic_env_id(self) -> str:
        """The Gymnasium id of the task's synthetic env (registered when the zoo has models
        for the task): ``S2P/CheetahRun-v0`` -> ``S2P/CheetahRun-Synthetic-v0``."""
        name, _, version = self.env_id.rpartition("-")
        return f"{name}-Synthetic-{version}"

    @property
    def model_task(self) -> str:
        """The task whose pretrained models (zoo entry) this task's synthetic env runs."""
        return self.models_from or self.name

    def state_reward_function(self):
        """The function of ``state_reward``, imported (``None`` when the task has none)."""
        return _entry_point(self.state_reward)

    def next_state_reward_function(self):
        """The function of ``next_state_reward``, imported.

        Raises:
            ValueError: the task has none.
        """
        if self.next_state_reward is None:
            having = sorted(name for name, spec in TASKS.items() if spec.next_state_reward)
            raise ValueError(
                f"{self.name} has no reward computed from the next state (tasks that have "
                f"one: {having}); use --reward model."
            )
        return _entry_point(self.next_state_reward)

    @property
    def has_reference_scores(self) -> bool:
        """Whether the paper gives expert and random scores for normalisation."""
        return self.expert_score is not None and self.random_score is not None


def _entry_point(name: str | None):
    """The function ``"module:function"`` names, imported; ``None`` for ``None``."""
    if name is None:
        return None
    module_name, function_name = name.split(":")
    return getattr(importlib.import_module(module_name), function_name)


_CHEETAH_STATE = (("position", 8), ("velocity", 9))
# cheetah's position is qpos without rootx: rootz, then rooty, the torso's unlimited pitch
_CHEETAH_PITCH = 1
_WALKER_STATE = (("orientations", 14), ("height", 1), ("velocity", 9))

# Rows follow the paper's appendix table (expert score, random score, action repeat,
# policy steps per episode). Every dm_control task here has a 1000-control-step time limit,
# so policy steps = 1000 / action repeat.
TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec(
            name="cheetah-run",
            env_id="S2P/CheetahRun-v0",
            domain="cheetah",
            task="run",
            action_repeat=4,
            episode_steps=250,
            state_layout=_CHEETAH_STATE,
            unbounded_angles=(_CHEETAH_PITCH,),
            expert_score=900.0,
            random_score=12.6,
        ),
        TaskSpec(
            name="walker-walk",
            env_id="S2P/WalkerWalk-v0",
            domain="walker",
            task="walk",
            action_repeat=2,
            episode_steps=500,
            state_layout=_WALKER_STATE,
            expert_score=970.0,
            random_score=43.2,
        ),
        TaskSpec(
            name="walker-run",
            env_id="S2P/WalkerRun-v0",
            domain="walker",
            task="run",
            action_repeat=2,
            episode_steps=500,
            state_layout=_WALKER_STATE,
            expert_score=790.0,
            random_score=25.2,
            zero_shot=True,
        ),
        TaskSpec(
            name="ball-in-cup-catch",
            env_id="S2P/BallInCupCatch-v0",
            domain="ball_in_cup",
            task="catch",
            action_repeat=4,
            episode_steps=250,
            state_layout=(("position", 4), ("velocity", 4)),
            expert_score=976.0,
            random_score=25.1,
            next_state_reward="s2p_gym.envs.next_state_rewards:ball_in_cup_catch_reward",
        ),
        TaskSpec(
            name="cartpole-swingup",
            env_id="S2P/CartpoleSwingup-v0",
            domain="cartpole",
            task="swingup",
            action_repeat=8,
            episode_steps=125,
            state_layout=(("position", 3), ("velocity", 2)),
            expert_score=979.0,
            random_score=61.8,
        ),
        TaskSpec(
            name="reacher-easy",
            env_id="S2P/ReacherEasy-v0",
            domain="reacher",
            task="easy",
            action_repeat=4,
            episode_steps=250,
            state_layout=(("position", 2), ("to_target", 2), ("velocity", 2)),
            expert_score=906.0,
            random_score=2.1,
            # The target is placed by moving its geom, which the physics state does not hold.
            scene_fields=(("geom_pos", "target", "x"), ("geom_pos", "target", "y")),
            next_state_reward="s2p_gym.envs.next_state_rewards:reacher_easy_reward",
            unbounded_angles=(0,),  # the shoulder; the wrist's range is +-160 degrees
        ),
        TaskSpec(
            name="finger-spin",
            env_id="S2P/FingerSpin-v0",
            domain="finger",
            task="spin",
            action_repeat=2,
            episode_steps=500,
            state_layout=(("position", 4), ("velocity", 3), ("touch", 2)),
            expert_score=882.0,
            random_score=125.2,
            uncertainty_penalty=1.0,
        ),
        TaskSpec(
            name="cheetah-jump",
            env_id="S2P/CheetahJump-v0",
            domain="cheetah",
            task="jump",
            action_repeat=4,
            episode_steps=250,
            state_layout=_CHEETAH_STATE,
            unbounded_angles=(_CHEETAH_PITCH,),
            loader="s2p_gym.envs.cheetah_jump:load",
            zero_shot=True,
            models_from="cheetah-run",
            state_reward="s2p_gym.envs.cheetah_jump:jump_reward_from_states",
        ),
    )
}


def get_task(name: str) -> TaskSpec:
    """Returns the task called ``name`` (``"cheetah-run"``), with the known names on error."""
    try:
        return TASKS[name]
    except KeyError:
        known = ", ".join(TASKS)
        raise KeyError(f"Unknown S2P task {name!r}; known tasks: {known}.") from None


def task_for_env_id(env_id: str) -> TaskSpec:
    """Returns the task registered as ``env_id`` (``"S2P/CheetahRun-v0"``)."""
    for spec in TASKS.values():
        if spec.env_id == env_id:
            return spec
    known = ", ".join(spec.env_id for spec in TASKS.values())
    raise KeyError(f"No S2P task is registered as {env_id!r}; known ids: {known}.")


def normalized_score(task: str | TaskSpec, episode_return: float) -> float:
    """D4RL-style normalised score: ``100 * (return - random) / (expert - random)``.

    Raises:
        ValueError: if the task has no reference scores (the zero-shot cheetah-jump).
    """
    spec = get_task(task) if isinstance(task, str) else task
    if not spec.has_reference_scores:
        raise ValueError(
            f"Task {spec.name!r} has no expert/random reference scores in the paper, so its "
            "returns cannot be normalised; report raw returns instead."
        )
    assert spec.expert_score is not None and spec.random_score is not None
    return 100.0 * (episode_return - spec.random_score) / (spec.expert_score - spec.random_score)
