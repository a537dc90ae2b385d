"""Free-space path following (paper, section V-A).

Four fixed via-points on a plane at constant x in front of the robot must be passed in order
(within ``HIT_RADIUS`` = 5 cm). The via-points are defined relative to the end effector's
nominal start position, so the task is the same for every arm. A via-point counts as passed when
the path the end effector swept during the control step (the polyline through its positions at
the 25 physics steps and at the step's end) enters the sphere, not only when the step ends
inside it: an action space that moves far per step (joint_torque under PPO's initial noise moves
6.5 cm per step, up to 15) is not penalised for its step length. Several via-points can be passed
in one step, in order.

Horizon: ``TIME_LIMIT`` = 10 s, 200 control steps. The paper gives none; its lineage's
environment classes only carry robosuite's default (1000 steps), not a task choice. Our rule:
about three times what the scripted fixed medium-impedance reference needs (60 steps on the Panda,
61 on the Sawyer; ee_high 47-48), so that a learner may be far slower than a hand-written solution
while the completion bonus, proportional to the remaining steps, still rewards speed; the same
10 s as the door. Under this horizon the scripted ee_low passes all four via-points at step 196
on the Panda (4 steps to spare: it moves at the action's 5 cm limit all the way) and only three
on the Sawyer: whether ee_low can learn the task at all is therefore decided by the horizon, and
a shorter one (< 196 steps) would make the paper's finding hold by construction.

Reward per control step (all terms reported in ``task.last_reward_terms``):

* ``dense``: ``DENSE_WEIGHT / (1 + d / DENSE_SCALE)`` with d the distance to the next via-point
  (m): small, inverse to the distance;
* ``hit``: ``HIT_BONUS`` when the next via-point is reached;
* ``complete``: ``COMPLETION_BONUS_PER_STEP`` x remaining control steps, once, when the last
  via-point is reached; the episode then continues (dense and hit terms are 0 afterwards);
* ``energy``: ``-energy_penalty`` x sum_i |tau_i| dt over the step (N m s), the paper's phase-2
  penalty; 0 unless ``energy_penalty`` is set (phase 2 uses ``PHASE2_ENERGY_PENALTY``);
* ``diverged``: if the physics diverges, ``-(HIT_BONUS + energy_penalty x E_avg x remaining
  steps)`` with E_avg the episode's energy per step so far, and the episode ends as a failure:
  a via-point's worth, plus the energy the rest of the episode would have cost, so that in
  phase 2 diverging never saves the energy penalty.

Observations: end-effector pose and velocity, the via-points and their checked flags (paper);
``joint_observations=True`` adds ``joint_pos`` / ``joint_vel`` (a sensitivity check).

Success: fraction of the four via-points passed.

Start state (each episode): the home pose plus ``N(0, start_noise^2)`` noise on every joint
(0.02 rad by default, robosuite's initialisation noise), at rest; the via-points stay fixed.
"""

from __future__ import annotations

import math

import numpy as np
from dm_control.composer.observation import observable

from vicesbook.tasks.base import CONTROL_TIMESTEP, START_NOISE, ControlledTask, joint_observables
from vicesbook.tasks.settings import resolve_settings

# Via-point offsets from the nominal end-effector start, m: a 30 cm x 20 cm loop in the y-z plane
# (constant x), the first one off the start so that the arm must move to score.
VIA_OFFSETS = np.array([[0.0, 0.15, 0.10], [0.0, 0.15, -0.10], [0.0, -0.15, -0.10],
                        [0.0, -0.15, 0.10]])
HIT_RADIUS = 0.05  # m, paper
HIT_BONUS = 10.0
DENSE_WEIGHT = 0.1
DENSE_SCALE = 0.05  # m
COMPLETION_BONUS_PER_STEP = 0.5
TIME_LIMIT = 10.0  # s: 200 control steps (rule in the module docstring)
DIVERGENCE_PENALTY = HIT_BONUS  # no termination penalty here: a via-point's worth (+ energy)
# Phase-2 energy coefficient, 1/(N m s): the scripted ee_medium / vices episode on the Panda
# (paper profile, seed 0) integrates 366.6 N m s of |tau| over its 200 steps against a phase-1
# return of 110.7, so 0.075 makes its energy term -27.5, a quarter (25 %) of that return: large
# enough that saving energy pays, small enough that a via-point (10) is worth more than the
# energy of the whole episode's first 40 % . (The previous 0.01 gave -3.7 against 108: 3 %.)
PHASE2_ENERGY_PENALTY = 0.075


def dense_reward(settings, distance: float) -> float:
    """The dense term of one control step at ``distance`` (m) from the target via-point under
    ``settings`` (a :class:`~vicesbook.tasks.settings.PathSettings`): ``dense_weight / (1 + d /
    DENSE_SCALE)`` (``inverse``, paper_text) or ``dense_weight (1 - tanh 5d)`` (``tanh``,
    lineage)."""
    if settings.dense == "inverse":
        return settings.dense_weight / (1.0 + distance / DENSE_SCALE)
    return settings.dense_weight * (1.0 - np.tanh(5.0 * distance))


def first_segment_within(points: np.ndarray, center: np.ndarray, radius: float) -> int | None:
    """Index of the first segment of the polyline ``points`` (m, (n, 3)) that passes within
    ``radius`` of ``center`` (closest point of each segment), or None."""
    # every segment lies in the ball around the last point that holds all the points: a ball
    # farther than radius from center (by more than any rounding) has no segment within it,
    # which is the answer of the exact test below, at a tenth of its cost (the usual step)
    spread = points - points[-1]
    reach = math.sqrt(float((spread * spread).sum(axis=1).max()))
    gap = center - points[-1]
    if math.sqrt(float(gap @ gap)) > radius + reach + 1e-9:
        return None
    return _first_segment_within_exact(points, center, radius)


def _first_segment_within_exact(points: np.ndarray, center: np.ndarray,
                                radius: float) -> int | None:
    a, ab = points[:-1], np.diff(points, axis=0)
    length2 = np.einsum("ij,ij->i", ab, ab)
    t = np.einsum("ij,ij->i", center - a, ab) / np.maximum(length2, 1e-18)
    closest = a + np.clip(t, 0.0, 1.0)[:, None] * ab
    gap = closest - center
    inside = np.flatnonzero(np.einsum("ij,ij->i", gap, gap) < radius * radius)
    return int(inside[0]) if inside.size else None


class PathFollowing(ControlledTask):
    """Path following with any robot and action space (no tool, no contact)."""

    def __init__(self, robot: str = "panda", action_space: str = "vices",
                 energy_penalty: float = 0.0, time_limit: float | None = None,
                 action_space_options: dict | None = None, profile=None,
                 start_noise: float = START_NOISE, joint_observations: bool = False,
                 settings=None) -> None:
        self.energy_penalty = energy_penalty
        self.joint_observations = joint_observations
        self.n_hit = 0
        self._terms: dict[str, float] = {}
        # settings: "paper_text" (default), "lineage" or a PathSettings (vicesbook.tasks.settings);
        # time_limit None: the settings' horizon (ControlledTask)
        self.settings = resolve_settings("path_following", settings)
        super().__init__(robot, action_space, tool=None, time_limit=time_limit,
                         terminate_on_joint_limit=False,
                         action_space_options=action_space_options, profile=profile,
                         start_noise=start_noise)

    DIVERGENCE_PENALTY = DIVERGENCE_PENALTY

    def divergence_penalty(self) -> float:
        # the episode before the diverging step (which after_step has already counted)
        done = max(self.meters.steps - 1, 0)
        steps_total = int(round(self.time_limit / CONTROL_TIMESTEP))
        per_step = self.step_meters.start_energy / max(done, 1)
        return float(self.settings.hit_bonus
                     + self.energy_penalty * per_step * max(steps_total - done, 0))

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
        self._update_settings(physics, {"dense": 0.0, "hit": 0.0, "complete": 0.0,
                                        "energy": 0.0})

    def _update_settings(self, physics, terms: dict) -> None:
        """``_update``'s reward terms under the task settings (paper_text: the terms of the
        module docstring; lineage: the authors' FreeSpaceTrajEnv reward, see PathSettings)."""
        st = self.settings
        n = len(self.via_points)
        steps_total = int(round(self.time_limit / CONTROL_TIMESTEP))
        hit_now = False
        if self.n_hit < n:
            if st.hit_check == "swept":
                path = np.vstack((self.step_meters.ee_pos, self._ee(physics)))
                start = 0
                while self.n_hit < n:
                    i = first_segment_within(path[start:], self.via_points[self.n_hit],
                                             HIT_RADIUS)
                    if i is None:
                        break
                    start += i
                    self._mark_hit(physics, terms)
                    hit_now = True
            elif self.distance_to_next(physics) < HIT_RADIUS:
                self._mark_hit(physics, terms)
                hit_now = True
            if self.n_hit == n and hit_now:
                terms["complete"] = st.completion_bonus_per_step * (steps_total - self.meters.steps)
        if self.n_hit < n or st.after_completion == "last_point":
            # lineage: the step of a hit earns the hit bonus instead of the dense term
            if not (hit_now and st.dense == "tanh"):
                d = (self.distance_to_next(physics) if self.n_hit < n else
                     float(np.linalg.norm(self._ee(physics) - self.via_points[-1])))
                terms["dense"] = dense_reward(st, d)
        step_energy = self.meters.energy - self._energy_before
        self._energy_before = self.meters.energy
        terms["energy"] = -self.energy_penalty * step_energy
        self._terms = terms

    def _mark_hit(self, physics, terms: dict) -> None:
        terms["hit"] += self.settings.hit_bonus
        physics.bind(self._markers[self.n_hit]).rgba = [0.2, 0.8, 0.3, 0.5]
        self.n_hit += 1

    def _reward(self, physics):
        return sum(self._terms.values()), self._terms

    def _success(self, physics) -> float:
        return self.n_hit / len(self.via_points)

    def _extra_observables(self) -> dict:
        def via_points(physics):  # task frame (see vicesbook.tasks.base)
            return (self.via_points - self.ee_home).ravel()

        def checked(physics):
            return (np.arange(len(VIA_OFFSETS)) < self.n_hit).astype(float)

        obs = joint_observables(self._arm) if self.joint_observations else {}
        obs.update(via_points=observable.Generic(via_points),
                   via_checked=observable.Generic(checked))
        return obs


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

