"""Free-space path following (paper, section V-A).

Four fixed via-points on a plane at constant x in front of the robot must be passed in order
(within ``HIT_RADIUS`` = 5 cm). The via-points are defined relative to the end effector's
nominal start position, so the task is the same for every arm.

Reward per control step (all terms reported in ``task.last_reward_terms``):

* ``dense``: ``DENSE_WEIGHT / (1 + d / DENSE_SCALE)`` with d the distance to the next via-point
  (m): small, inverse to the distance;
* ``hit``: ``HIT_BONUS`` when the next via-point is reached;
* ``complete``: ``COMPLETION_BONUS_PER_STEP`` x remaining control steps, once, when the last
  via-point is reached; the episode then continues (dense and hit terms are 0 afterwards);
* ``energy``: ``-energy_penalty`` x sum_i |tau_i| dt over the step (N m s), the paper's phase-2
  penalty; 0 unless ``energy_penalty`` is set.

Success: fraction of the four via-points passed.
"""

from __future__ import annotations

import numpy as np
from dm_control.composer.observation import observable

from vicesbook.tasks.base import CONTROL_TIMESTEP, ControlledTask

# Via-point offsets from the nominal end-effector start, m: a 30 cm x 20 cm loop in the y-z plane
# (constant x), the first one off the start so that the arm must move to score.
VIA_OFFSETS = np.array([[0.0, 0.15, 0.10], [0.0, 0.15, -0.10], [0.0, -0.15, -0.10],
                        [0.0, -0.15, 0.10]])
HIT_RADIUS = 0.05  # m, paper
HIT_BONUS = 10.0
DENSE_WEIGHT = 0.1
DENSE_SCALE = 0.05  # m
COMPLETION_BONUS_PER_STEP = 0.5
TIME_LIMIT = 10.0  # s: 200 control steps


class PathFollowing(ControlledTask):
    """Path following with any robot and action space (no tool, no contact)."""

    def __init__(self, robot: str = "panda", action_space: str = "vices",
                 energy_penalty: float = 0.0, time_limit: float = TIME_LIMIT,
                 action_space_options: dict | None = None) -> None:
        self.energy_penalty = energy_penalty
        self.n_hit = 0
        self._terms: dict[str, float] = {}
        super().__init__(robot, action_space, tool=None, time_limit=time_limit,
                         terminate_on_joint_limit=False,
                         action_space_options=action_space_options)

    def _build_scene(self) -> None:
        self._markers = [
            self._arena.mjcf_model.worldbody.add(
                "site", name=f"via{i}", type="sphere", size=[HIT_RADIUS], rgba=[0.9, 0.3, 0.2, 0.3])
            for i in range(len(VIA_OFFSETS))
        ]

    def after_compile(self, physics, random_state) -> None:
        super().after_compile(physics, random_state)
        self.via_points = self.ee_home + VIA_OFFSETS
        physics.bind(self._markers).pos = self.via_points
        self._ee_site_id = physics.model.name2id(self._arm.ee_site.full_identifier, "site")

    def _initialize_episode(self, physics, random_state) -> None:
        self.n_hit = 0
        self._energy_before = 0.0
        physics.bind(self._markers).rgba = [0.9, 0.3, 0.2, 0.3]

    def _ee(self, physics) -> np.ndarray:
        return physics.data.site_xpos[self._ee_site_id]

    def distance_to_next(self, physics) -> float:
        if self.n_hit >= len(self.via_points):
            return 0.0
        return float(np.linalg.norm(self._ee(physics) - self.via_points[self.n_hit]))

    def _update(self, physics) -> None:
        """Check the next via-point and compute this step's reward terms."""
        terms = {"dense": 0.0, "hit": 0.0, "complete": 0.0, "energy": 0.0}
        n = len(self.via_points)
        if self.n_hit < n:
            if self.distance_to_next(physics) < HIT_RADIUS:
                terms["hit"] = HIT_BONUS
                physics.bind(self._markers[self.n_hit]).rgba = [0.2, 0.8, 0.3, 0.5]
                self.n_hit += 1
                if self.n_hit == n:
                    steps_total = int(round(self.time_limit / CONTROL_TIMESTEP))
                    terms["complete"] = COMPLETION_BONUS_PER_STEP * (steps_total - self.meters.steps)
            if self.n_hit < n:
                terms["dense"] = DENSE_WEIGHT / (1.0 + self.distance_to_next(physics) / DENSE_SCALE)
        step_energy = self.meters.energy - self._energy_before
        self._energy_before = self.meters.energy
        terms["energy"] = -self.energy_penalty * step_energy
        self._terms = terms

    def _reward(self, physics):
        return sum(self._terms.values()), self._terms

    def _success(self, physics) -> float:
        return self.n_hit / len(self.via_points)

    def _extra_observables(self) -> dict:
        def via_points(physics):  # task frame (see vicesbook.tasks.base)
            return (self.via_points - self.ee_home).ravel()

        def checked(physics):
            return (np.arange(len(VIA_OFFSETS)) < self.n_hit).astype(float)

        return {"via_points": observable.Generic(via_points),
                "via_checked": observable.Generic(checked)}


def scripted_policy(env, step_gain: float = 1.0):
    """Reference solution in end-effector space: head for the next via-point at up to 5 cm per
    step (``ee_*`` or ``vices`` spaces; VICES uses stiffness 150 and critical damping)."""
    task = env.task
    space = task.controller.space
    physics = env.physics
    limit = space.field("delta_pos").high
    if task.n_hit >= len(task.via_points):
        target = task.via_points[-1]
    else:
        target = task.via_points[task.n_hit]
    delta = np.clip(step_gain * (target - task._ee(physics)), -limit, limit)
    values = {"delta_pos": delta}
    if space.name == "vices":
        values.update(stiffness=150.0, damping_ratio=1.0)
    return space.encode(**values)

