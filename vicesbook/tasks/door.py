"""Door opening (paper, section V-B): a 1-DoF hinged door with friction, a vertical bar handle
caged by a closed gripper, goal 60 degrees.

Geometry (relative to the gripper's home pose, so that every arm sees the same door): the
handle bar stands vertically in the middle of the gripper's cage, ``HANDLE_RADIUS`` = 0.25 m from
the hinge axis and ``STANDOFF`` = 0.10 m in front of the leaf; the door opens away from the robot
(positive angle = push), from 0 to 90 degrees (hinge range).

Hinge dynamics (our choice; the paper gives no numbers): dry friction ``HINGE_FRICTION`` = 2.5 N m
(MuJoCo ``frictionloss``) and viscous damping ``HINGE_DAMPING`` = 1 N m s/rad. The friction
needs 2.5 / 0.25 = 10 N at the handle before the door moves. With a delta action of at most
5 cm, an end-effector impedance policy pushes with at most about Lambda kp 0.05 m: at ee_low
(kp = 10 1/s^2) that is ~5 N on the Panda and ~3 N on the Sawyer (Lambda_xx ~ 10 and 6 kg), below
the friction; ee_medium (~75 N) and vices can. That bound is static. A *steady* ee_low push cannot
open the door (the scripted policy stalls; a push along the handle's arc moves it ~4 degrees in
10 s), but a learned one does more: the campaign's door ee_low seed 0 opens it to 25-34 degrees
(success ~0.58, never the goal) by wiggling, with near bang-bang wrist rotations and pumping up
and down the bar, which give the caged handle contact forces of 20-40 N, several times the static
push. With the rotations or the vertical motion zeroed, the same policy moves the door less than
2 degrees. (The paper: ee_low "cannot exert high enough forces to overcome the friction".) The
friction is not tuned to make any finding come out; it is a hinge a 40 N payload arm opens with a
quarter of its payload. Leaf: 0.35 x 0.8 x 0.02 m, 4 kg.

Reward per control step (terms in ``task.last_reward_terms``):

* ``progress``: ``PROGRESS_WEIGHT (|theta_prev - theta_goal| - |theta - theta_goal|) / theta_goal``;
* ``bonus``: ``BONUS`` while |theta - theta_goal| < 5 degrees;
* ``force``: ``-FORCE_WEIGHT`` x the step's time-averaged excess over the payload,
  ``mean_k max(0, F_k - 40 N) / 40 N`` over the 25 physics steps k: every substep above the
  payload counts, in proportion to its excess and duration (a one-substep spike at first contact
  costs 1/25 of the same force held for the whole step). F_k is the **sum of the magnitudes** of
  the contact forces between the robot and the door (normal and friction; the net vector would
  cancel the two fingers' opposing pushes), plus contact torques converted to forces as
  ``|tau| / CONTACT_TORQUE_LEVER`` (0.05 m, the tcp-to-flange distance). The condim-3 finger
  contacts carry no torque themselves: a torque the gripper puts on the handle is a couple of
  finger forces, and the sum of magnitudes counts both (the paper: "forces and torques exerted on
  the environment that go beyond the payload");
* ``collision``: ``-COLLISION_PENALTY`` in steps where an arm link (not the gripper) touches
  the door;
* ``joint_limit``: ``-JOINT_LIMIT_PENALTY``, and the episode terminates;
* ``diverged``: ``-DIVERGENCE_PENALTY`` = ``-JOINT_LIMIT_PENALTY`` if the physics diverges (the
  episode ends and counts as a failure), so that diverging is never cheaper than a joint limit.

Observations: end-effector pose and velocity, door angle and velocity (paper);
``joint_observations=True`` adds ``joint_pos`` / ``joint_vel`` (a sensitivity check).

Success (paper): ``1 - |theta - theta_goal| / theta_goal``.

Start state (each episode): the door closed at rest; the arm at its home pose plus
``N(0, start_noise^2)`` joint noise (0.02 rad by default), then moved by inverse kinematics so
that the cage centre sits at its home position plus ``U(-1 cm, 1 cm)`` along the bar (z) and the
fingers' width (y), with the noisy tool orientation kept: the handle stays caged.
"""

from __future__ import annotations

import mujoco
import numpy as np
from dm_control import composer, mjcf
from dm_control.composer.observation import observable

from vicesbook.control.ik import solve_ik
from vicesbook.control.interpolation import rotate_quat
from vicesbook.control.operational import orientation_error
from vicesbook.tasks.base import START_NOISE, ControlledTask, joint_observables
from vicesbook.tasks.settings import resolve_settings

THETA_GOAL = np.deg2rad(60.0)  # rad, paper
BONUS_TOLERANCE = np.deg2rad(5.0)  # rad, paper
HANDLE_RADIUS = 0.25  # m, hinge axis to handle axis
STANDOFF = 0.10  # m, handle axis in front of the leaf (clears the Sawyer's wrist link)
BAR_RADIUS = 0.012  # m
HINGE_FRICTION = 2.5  # N m (frictionloss)
HINGE_DAMPING = 1.0  # N m s / rad
PROGRESS_WEIGHT = 10.0
BONUS = 1.0
FORCE_WEIGHT = 1.0
COLLISION_PENALTY = 1.0
JOINT_LIMIT_PENALTY = 10.0
DIVERGENCE_PENALTY = JOINT_LIMIT_PENALTY  # the harshest termination penalty of the task
TIME_LIMIT = 10.0  # s: 200 control steps
START_OFFSET = 0.01  # m: the cage's start offset range along the bar and the fingers (caged)
XYAXES_SIDE = [0.982, -0.189, 0, 0.083, 0.433, 0.898]  # camera looking at (0.5, 0.05, 0.95)
# The authors' PandaDoor reward (settings reward="lineage"): final_reward, max_hinge_diff,
# max_hinge_vel, door_shaped_reward, velocity_penalty
LINEAGE_GOAL_REWARD = 500.0
LINEAGE_GOAL_TOLERANCE = 0.05  # rad
LINEAGE_GOAL_SPEED = 0.1  # rad/s
LINEAGE_SHAPED_WEIGHT = 30.0  # per rad
LINEAGE_VELOCITY_WEIGHT = 10.0  # per rad/s
LINEAGE_GOAL = 1.04  # rad, their hinge_goal (the paper's 60 deg, 1.047 rad, scores success)
# their handle term (run argument handle_reward true): +1 while the grip site is within
# dist_threshold (5 cm) of the handle in x-y and 2 cm in z, else 0.5 (1 - tanh(3 d_xy))
LINEAGE_HANDLE_REWARD = 1.0
LINEAGE_HANDLE_SHAPED = 0.5
LINEAGE_HANDLE_XY = 0.05  # m
LINEAGE_HANDLE_Z = 0.02  # m


ON_HANDLE_ROBOTS = ("panda",)  # the authors start only their PandaDoor on the handle


def on_handle_qpos(arm, margin: float) -> tuple[float, ...]:
    """The lineage door's ``on_handle`` start (see DoorSettings), first step: the Panda's home
    pose with joint 7 ``margin`` rad (0.61) above its lower limit, q7 = -2.2877 rad. That is the
    side the wrist turns towards when the cage turns with the leaf (our closed gripper is
    mounted at another angle than the authors' Franka hand, so their +2.2877 rad mirrors to
    -2.2877 here): a policy that turns the wrist with the door meets the limit after ~0.5 rad,
    one that holds the tool's orientation opens the door (tests/test_task_settings.py). Other
    arms keep their home pose: the authors' code starts only the Panda on the handle.

    Joint 7's axis is 7.3 deg off the vertical at home (the tool mount's pitch makes the tool
    vertical there), so this turn alone tilts the tool 14.6 deg and jams the bar between the
    palm and both fingers; :func:`level_on_handle_qpos` then levels it."""
    q = list(arm.home_qpos)
    if arm.spec.name not in ON_HANDLE_ROBOTS:
        return tuple(q)
    q[-1] = float(arm.joints[-1].range[0]) + float(margin)
    return tuple(q)


def level_on_handle_qpos(controller, ee_pos: np.ndarray, ee_rot: np.ndarray) -> tuple[float, ...]:
    """The ``on_handle`` start, second step: from the turned posture (the arm at it, the tool at
    ``ee_pos`` with rotation ``ee_rot``), rotate the tool by the smallest rotation that points
    its z axis straight down again, with joint 7 held at its turned angle and the tool centre
    kept in place (inverse kinematics over joints 1-6). The cage is then the paper_text home's
    turned about the vertical bar and holds the bar without touching it, and the joint-7 margin
    to the limit is exactly ``on_handle_margin``. Levelling was added at the fifth registration
    of ``plan.toml``: before it, the tilted tool pressed on the bar from the first step (a
    contact at reset in every lineage episode, up to 2.7 kN in one of the twenty evaluation
    starts)."""
    z, down = ee_rot[:, 2], np.array([0.0, 0.0, -1.0])
    axis = np.cross(z, down)
    sin = float(np.linalg.norm(axis))
    turn = np.eye(3)
    if sin > 1e-12:
        quat = np.empty(4)
        mujoco.mju_axisAngle2Quat(quat, axis / sin, float(np.arctan2(sin, z @ down)))
        flat = np.empty(9)
        mujoco.mju_quat2Mat(flat, quat)
        turn = flat.reshape(3, 3)
    goal = np.empty(4)
    mujoco.mju_mat2Quat(goal, (turn @ ee_rot).ravel())
    last = len(controller.arm.joints) - 1
    err = solve_ik(controller, ee_pos, goal, fixed=(last,), max_iters=300)
    if err > 1e-4:
        raise RuntimeError(f"levelling the on_handle start left a pose error of {err:.2e}")
    return tuple(float(x) for x in controller.physics.bind(controller.arm.joints).qpos)


class Door(composer.Entity):
    """A hinged door leaf with a vertical bar handle; its origin is on the hinge axis at the
    height of the gripper's cage centre."""

    def _build(self, name: str = "door", friction: float = HINGE_FRICTION,
               damping: float = HINGE_DAMPING) -> None:
        self._root = mjcf.RootElement(model=name)
        wb = self._root.worldbody
        wb.add("geom", name="post", type="box", size=[0.02, 0.02, 0.45], pos=[0.01, 0.03, -0.1],
               rgba=[0.45, 0.3, 0.2, 1], contype=0, conaffinity=0, group=1)
        self._leaf = wb.add("body", name="leaf")
        self._hinge = self._leaf.add("joint", name="hinge", type="hinge", axis=[0, 0, 1],
                                     range=[0.0, np.pi / 2], limited=True,
                                     frictionloss=friction, damping=damping)
        self._leaf.add("geom", name="leaf", type="box", size=[0.01, 0.175, 0.4],
                       pos=[0.01, -0.19, -0.1], mass=4.0, rgba=[0.75, 0.6, 0.45, 1])
        self._leaf.add("geom", name="standoff", type="box", size=[STANDOFF / 2, 0.01, 0.01],
                       pos=[-STANDOFF / 2, -HANDLE_RADIUS, -0.13], mass=0.05,
                       rgba=[0.6, 0.6, 0.65, 1])
        self._handle = self._leaf.add("geom", name="handle", type="cylinder",
                                      size=[BAR_RADIUS, 0.085], pos=[-STANDOFF, -HANDLE_RADIUS, -0.065],
                                      mass=0.1, rgba=[0.6, 0.6, 0.65, 1], friction=[0.3, 0.005, 0.0001])

    @property
    def mjcf_model(self):
        return self._root

    @property
    def hinge(self):
        return self._hinge

    @property
    def handle(self):
        return self._handle


def handle_position(hinge_pos: np.ndarray, theta: float) -> np.ndarray:
    """World position of the handle axis (at cage height) for a door angle theta (rad)."""
    offset = np.array([-STANDOFF, -HANDLE_RADIUS])
    c, s = np.cos(theta), np.sin(theta)
    xy = hinge_pos[:2] + np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])
    return np.array([xy[0], xy[1], hinge_pos[2]])


def door_success(theta: float) -> float:
    """The paper's success: ``1 - |theta - theta_goal| / theta_goal``."""
    return 1.0 - abs(theta - THETA_GOAL) / THETA_GOAL


class DoorOpening(ControlledTask):
    """Door opening with the closed gripper."""

    def __init__(self, robot: str = "panda", action_space: str = "vices",
                 time_limit: float | None = None, action_space_options: dict | None = None,
                 profile=None, start_noise: float = START_NOISE,
                 joint_observations: bool = False, settings=None) -> None:
        self.joint_observations = joint_observations
        # settings: "paper_text" (default), "lineage" or a DoorSettings (vicesbook.tasks.settings)
        self.settings = resolve_settings("door", settings)
        self.terminate_on_collision = self.settings.arm_contact == "terminate"
        super().__init__(robot, action_space, tool="closed_gripper", time_limit=time_limit,
                         terminate_on_joint_limit=True, action_space_options=action_space_options,
                         profile=profile, start_noise=start_noise)
        if self.settings.start == "on_handle":
            self._on_handle_turned = on_handle_qpos(self._arm, self.settings.on_handle_margin)
            self._arm.home_qpos = self._on_handle_turned

    video_camera = "door_side"
    DIVERGENCE_PENALTY = DIVERGENCE_PENALTY

    def divergence_penalty(self) -> float:
        # at least the harshest termination penalty of the settings (lineage: the arm contact's)
        terminal = (self.settings.arm_contact_penalty
                    if self.settings.arm_contact == "terminate" or self.settings.reward == "lineage"
                    else 0.0)
        return float(max(DIVERGENCE_PENALTY, terminal))

    def _build_scene(self) -> None:
        self.door = Door(friction=self.settings.hinge_friction,
                         damping=self.settings.hinge_damping)
        self._door_frame = self._arena.attach(self.door)
        # from the side of the leaf: the cage, the handle and the opening door in view
        self._arena.mjcf_model.worldbody.add(
            "camera", name="door_side", pos=[0.25, -1.25, 1.6], fovy=45,
            xyaxes=XYAXES_SIDE)

    def environment_geoms(self) -> list:
        return list(self.door.mjcf_model.find_all("geom"))

    def after_compile(self, physics, random_state) -> None:
        if self.settings.start == "on_handle" and self._arm.spec.name in ON_HANDLE_ROBOTS:
            # the turned posture (set in __init__), then the tool levelled with joint 7 held
            self._arm.home_qpos = self._on_handle_turned
            super().after_compile(physics, random_state)
            self._arm.home_qpos = level_on_handle_qpos(self.controller, self.ee_home,
                                                       self._ee_home_rot)
        super().after_compile(physics, random_state)
        # hinge axis such that the handle axis passes through the cage centre at home
        self.hinge_pos = self.ee_home + np.array([STANDOFF, HANDLE_RADIUS, 0.0])
        physics.bind(self._door_frame).pos = self.hinge_pos
        self._hinge = physics.bind(self.door.hinge)

    def _initialize_episode(self, physics, random_state) -> None:
        self._hinge.qpos = 0.0
        self._hinge.qvel = 0.0
        self._theta_prev = 0.0
        # start randomisation: the base adds N(0, start_noise^2) joint noise to the home pose;
        # then inverse kinematics puts the cage back around the handle, U(-START_OFFSET,
        # START_OFFSET) along the bar (z) and along the fingers' width (y), keeping the noisy
        # tool orientation and, from that seed, a perturbed arm posture
        if self.start_noise > 0:
            physics.forward()
            noisy = self.controller.reader.read_kinematics(physics.data.ptr)
            offset = np.array([0.0, *random_state.uniform(-START_OFFSET, START_OFFSET, 2)])
            if self.settings.start == "on_handle":
                # the cage turned with the last joint: the fingers' width is the tool's y axis
                offset = offset[1] * self._ee_home_rot[:, 1] + np.array([0.0, 0.0, offset[2]])
            solve_ik(self.controller, self.ee_home + offset, noisy[1])

    def door_angle(self, physics) -> float:
        return float(self._hinge.qpos[0])

    def _update(self, physics) -> None:
        theta = self.door_angle(physics)
        err, err_prev = abs(theta - THETA_GOAL), abs(self._theta_prev - THETA_GOAL)
        self._theta_prev = theta
        st = self.settings
        if st.reward == "lineage":
            self._terms = self._lineage_terms(physics, theta)
            return
        terms = {
            "progress": PROGRESS_WEIGHT * (err_prev - err) / THETA_GOAL,
            "bonus": BONUS if err < BONUS_TOLERANCE else 0.0,
            "force": -self.force_penalty_now(),
            "collision": -st.arm_contact_penalty if self._collision_now else 0.0,
            "joint_limit": -JOINT_LIMIT_PENALTY if self._joint_limit_now else 0.0,
        }
        self._terms = terms

    def wrist_wrench(self) -> tuple[float, float]:
        """``(|F|, |tau|)``: the net contact force (N) the robot applies to the door and its
        torque about the tool centre point (N m), now: a wrist force-torque sensor's reading of
        the contacts, once per control step, as the authors' door reads its sensor."""
        force, torque = self._force_meter.net_wrench(self.controller.read_state().ee_pos_world)
        return float(np.linalg.norm(force)), float(np.linalg.norm(torque))

    def force_penalty_now(self) -> float:
        """This step's force penalty (>= 0) under the settings' ``force_penalty`` form."""
        st = self.settings
        if st.force_penalty == "excess_mean":
            return st.force_weight * self.step_meters.force_excess
        force, torque = self.wrist_wrench()
        penalty = st.force_weight * force if force > st.force_threshold else 0.0
        if torque > 0.1 * st.force_threshold:
            penalty += 10.0 * st.force_weight * torque
        return penalty

    def _lineage_terms(self, physics, theta: float) -> dict[str, float]:
        """The authors' PandaDoor reward (see DoorSettings): an arm contact or a joint limit
        gives the collision penalty instead of every other term."""
        st = self.settings
        theta_dot = float(self._hinge.qvel[0])
        terms = {"goal": 0.0, "shaped": 0.0, "velocity": 0.0, "force": 0.0, "handle": 0.0,
                 "unsafe": 0.0}
        if self._collision_now or self._joint_limit_now:
            terms["unsafe"] = -st.arm_contact_penalty
            return terms
        terms["handle"] = self.lineage_handle_term(theta)
        terms["force"] = -self.force_penalty_now()
        err = abs(LINEAGE_GOAL - theta)  # their goal, 1.04 rad
        if err < LINEAGE_GOAL_TOLERANCE and abs(theta_dot) < LINEAGE_GOAL_SPEED:
            terms["goal"] = LINEAGE_GOAL_REWARD
        else:
            terms["shaped"] = LINEAGE_SHAPED_WEIGHT * (LINEAGE_GOAL - err)
            terms["velocity"] = -LINEAGE_VELOCITY_WEIGHT * theta_dot
        return terms

    def lineage_handle_term(self, theta: float) -> float:
        """The authors' handle term: +1 with the tool centre point within 5 cm of the handle
        axis in x-y and 2 cm of the cage height in z, else 0.5 (1 - tanh(3 d_xy))."""
        tcp = self.controller.read_state().ee_pos_world
        handle = handle_position(self.hinge_pos, theta)
        d = float(np.linalg.norm(tcp[:2] - handle[:2]))
        if d < LINEAGE_HANDLE_XY and abs(tcp[2] - handle[2]) < LINEAGE_HANDLE_Z:
            return LINEAGE_HANDLE_REWARD
        return LINEAGE_HANDLE_SHAPED * (1.0 - np.tanh(3.0 * d))

    def _should_terminate(self, physics) -> bool:
        return bool(self.terminate_on_collision and self._collision_now)

    def _reward(self, physics):
        return sum(self._terms.values()), self._terms

    def _success(self, physics) -> float:
        return door_success(self.door_angle(physics))

    def _extra_observables(self) -> dict:
        obs = joint_observables(self._arm) if self.joint_observations else {}
        obs.update(
            door_angle=observable.Generic(lambda physics: np.atleast_1d(self._hinge.qpos.copy())),
            door_velocity=observable.Generic(
                lambda physics: np.atleast_1d(self._hinge.qvel.copy())),
        )
        return obs


def scripted_policy(env, lead: float = np.deg2rad(15.0)):
    """Reference solution: move the cage along the handle's arc, ``lead`` ahead of the door,
    turning the gripper with the leaf; stop at the goal. Works in ``ee_*`` and ``vices``. (A 15
    degree lead: with the paper profile's decoupled Lambda a 10 degree lead left the Sawyer 8-20
    degrees short of the goal.)"""
    task = env.task
    physics = env.physics
    space = task.controller.space
    theta = task.door_angle(physics)
    target_theta = min(theta + lead, THETA_GOAL + np.deg2rad(1.5))  # friction leaves it short
    state = task.controller.read_state()
    target = handle_position(task.hinge_pos, target_theta)
    limit = space.field("delta_pos").high
    delta_pos = np.clip(target - state.ee_pos_world, -limit, limit)
    # orientation: the home tool frame turned by the door angle about z
    # the tool's home orientation (paper_text: x forward, z down, see ArmSpec.tool_mount_quat;
    # the on_handle start turns it about the vertical)
    home_quat = (np.array([0.0, 1.0, 0.0, 0.0]) if task.settings.start == "home"
                 else task.ee_home_quat)
    goal_quat = rotate_quat(np.array([0.0, 0.0, theta]), home_quat)
    ori_limit = space.field("delta_ori").high
    delta_ori = np.clip(orientation_error(goal_quat, state.ee_quat_world), -ori_limit, ori_limit)
    values = {"delta_pos": delta_pos, "delta_ori": delta_ori}
    if space.name == "vices":
        values.update(stiffness=150.0, damping_ratio=1.0)
    return space.encode(**values)
