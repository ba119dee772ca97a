"""The named terms the suite's rewards are built from, reported in ``info["reward_terms"]``.

dm_control returns only the product of these terms; an offline learner or a dataset card can
use them to see *why* a step paid what it paid. Each function reads the physics after the
last physics step of a policy step.
"""

from __future__ import annotations

from collections.abc import Callable

from dm_control.utils import rewards


def _walker_terms(physics, task) -> dict[str, float]:
    from dm_control.suite import walker

    standing = rewards.tolerance(
        physics.torso_height(),
        bounds=(walker._STAND_HEIGHT, float("inf")),
        margin=walker._STAND_HEIGHT / 2,
    )
    upright = (1 + physics.torso_upright()) / 2
    terms = {
        "standing": float(standing),
        "upright": float(upright),
        "stand_reward": float((3 * standing + upright) / 4),
    }
    if task._move_speed:
        terms["move_reward"] = float(
            rewards.tolerance(
                physics.horizontal_velocity(),
                bounds=(task._move_speed, float("inf")),
                margin=task._move_speed / 2,
                value_at_margin=0.5,
                sigmoid="linear",
            )
        )
    return terms


def _cartpole_terms(physics, task) -> dict[str, float]:
    # The smooth swing-up reward: the product of these four terms.
    upright = (physics.pole_angle_cosine() + 1) / 2
    centered = (1 + rewards.tolerance(physics.cart_position(), margin=2)) / 2
    small_control = rewards.tolerance(
        physics.control(), margin=1, value_at_margin=0, sigmoid="quadratic"
    )[0]
    small_velocity = rewards.tolerance(physics.angular_vel(), margin=5).min()
    return {
        "upright": float(upright.mean()),
        "centered": float(centered),
        "small_control": float((4 + small_control) / 5),
        "small_velocity": float((1 + small_velocity) / 2),
    }


REWARD_TERMS: dict[str, Callable[..., dict[str, float]]] = {
    "cheetah-run": lambda physics, task: {"speed": float(physics.speed())},
    "cheetah-jump": lambda physics, task: {"jump_height": float(task.jump_height(physics))},
    "walker-walk": _walker_terms,
    "walker-run": _walker_terms,
    "cartpole-swingup": _cartpole_terms,
    "reacher-easy": lambda physics, task: {
        "finger_to_target_dist": float(physics.finger_to_target_dist())
    },
    "finger-spin": lambda physics, task: {"hinge_velocity": float(physics.hinge_velocity())},
    "ball-in-cup-catch": lambda physics, task: {"in_cup": float(physics.in_target())},
}
