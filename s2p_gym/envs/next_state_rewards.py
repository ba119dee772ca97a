"""Rewards computed from the next state, for tasks whose observed state decides the reward.

The dynamics ensemble's reward head learns a sparse reward as noise: it predicts far fewer
rewarded steps than the data holds, and its aleatoric std on the reward is what makes the
``max_var`` penalty large (docs/results/offline-rl.md, rung 1's inputs). Where the
state vector determines the reward, it can be computed from the predicted next state instead
(``augment --reward next-state``); the penalty still applies. Not in the paper, whose
Algorithm 1 takes the learned reward.

A policy step repeats its action for ``action_repeat`` physics steps and sums their rewards;
a stored transition holds only the state at the end, so each function scores the end state
once per repeated step.
"""

from __future__ import annotations

import numpy as np

from s2p_gym.tasks import get_task

# Reacher: dm_control's reward is 1 while the finger is within the target's and the
# finger's radii of the target's centre (``reacher.Reacher.get_reward``, a tolerance with no
# margin); the easy target is the big one.
REACHER_EASY_TARGET_RADIUS = 0.05
REACHER_FINGER_RADIUS = 0.01
# The finger-to-target vector's place in reacher's state (position 2, to_target 2, velocity 2).
REACHER_TO_TARGET = slice(2, 4)


def reacher_easy_reward(next_states: np.ndarray, initial_states: np.ndarray) -> np.ndarray:
    """``(B,)``: the action repeat where the finger ends the step inside the target, else 0
    (inexact only where the finger enters or leaves the target within the step)."""
    del initial_states  # the reward depends on the next state alone
    distance = np.linalg.norm(np.asarray(next_states)[:, REACHER_TO_TARGET], axis=1)
    inside = distance <= REACHER_EASY_TARGET_RADIUS + REACHER_FINGER_RADIUS
    return get_task("reacher-easy").action_repeat * inside.astype(np.float32)


# Ball-in-cup (``ball_in_cup.xml``): slide joints move the cup and the ball in x and z from
# their rest positions; the reward is 1 while the ball lies wholly inside the cup's target box
# (``ball_in_cup.Physics.in_target``), whose site sits 0.05 below the cup's origin.
BALL_IN_CUP_TARGET_AT_REST = np.array([0.0, 0.55])
BALL_IN_CUP_BALL_AT_REST = np.array([0.0, 0.2])
BALL_IN_CUP_TARGET_HALF_SIZE = 0.05  # in x and in z
BALL_IN_CUP_BALL_RADIUS = 0.025
# The joint positions in ball-in-cup's state (position: cup x, cup z, ball x, ball z).
BALL_IN_CUP_CUP, BALL_IN_CUP_BALL = slice(0, 2), slice(2, 4)


def ball_in_cup_catch_reward(next_states: np.ndarray, initial_states: np.ndarray) -> np.ndarray:
    """``(B,)``: the action repeat where the ball ends the step inside the cup, else 0."""
    del initial_states  # the reward depends on the next state alone
    states = np.asarray(next_states)
    target = states[:, BALL_IN_CUP_CUP] + BALL_IN_CUP_TARGET_AT_REST
    ball = states[:, BALL_IN_CUP_BALL] + BALL_IN_CUP_BALL_AT_REST
    margin = BALL_IN_CUP_TARGET_HALF_SIZE - BALL_IN_CUP_BALL_RADIUS
    inside = np.all(np.abs(target - ball) < margin, axis=1)
    return get_task("ball-in-cup-catch").action_repeat * inside.astype(np.float32)
