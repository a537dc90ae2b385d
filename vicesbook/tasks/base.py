"""The shared controlled-task base: arena, arm, action space at 500 Hz, meters, observables.

Timing (paper, section V): the policy acts every 50 ms (20 Hz); the physics steps every 2 ms; the
action space's controller runs at every physics step between ``mj_step1`` and ``mj_step2`` (fresh
kinematics), which :class:`ControlledEnvironment` arranges by overriding composer's substep.

Meters every task reports (``task.meters``, reset each episode):

* ``energy``: time integral of sum_i |tau_i| over the episode, N m s; the paper's proxy for
  electric energy (motor current, hence power, proportional to torque).
* ``force_mean`` / ``force_max``: norm of the net contact force the robot (arm and tool) applies
  to the environment, sampled at every physics step, N.
* ``joint_limit_hits``: control steps with a joint within ``JOINT_LIMIT_MARGIN`` of its range.
* ``collisions``: control steps with a contact between an arm link (not the tool) and the world.
* ``diverged``: the physics became invalid (MuJoCo flagged bad qpos/qvel/qacc); the episode then
  ends with reward 0 and discount 0 instead of raising.
* ``success``: the paper's per-task definition, updated every step.

Observations are expressed in the *task frame*: the robot base's axes, with the origin at the
tool's nominal (home) position. The paper uses the robot frame; shifting its origin to the home
tool position makes the same situation read the same numbers on every arm (the Panda's and the
Sawyer's home tool positions differ by 16 cm in y and 7 cm in z), which zero-shot transfer
between arms needs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import mujoco
import numpy as np
from dm_control import composer
from dm_control.composer.observation import observable
from dm_control.rl import control
from dm_env import specs

from vicesbook.control.action_spaces import N_SUBSTEPS
from vicesbook.control.loop import ArmController
from vicesbook.robots.arm import INTEGRATOR, PHYSICS_TIMESTEP, Arm

CONTROL_TIMESTEP = 0.05  # s, 20 Hz policy (paper, section V)
BASE_POS = (0.0, 0.0, 0.9)  # m: the arm's base on a 0.9 m pedestal above the floor
JOINT_LIMIT_MARGIN = 0.01  # rad: closer than this to a joint's range end counts as a limit hit
PAYLOAD = 40.0  # N: the robot's payload, above which forces are penalised (paper, section V)


@dataclass
class Meters:
    """Episode meters (see the module docstring for definitions and units)."""

    energy: float = 0.0
    force_sum: float = 0.0
    force_max: float = 0.0
    force_samples: int = 0
    joint_limit_hits: int = 0
    collisions: int = 0
    diverged: bool = False
    success: float = 0.0
    steps: int = 0

    @property
    def force_mean(self) -> float:
        return self.force_sum / max(self.force_samples, 1)

    def summary(self) -> dict:
        out = asdict(self)
        out.pop("force_sum")
        out.pop("force_samples")
        out["force_mean"] = self.force_mean
        return out


class Arena(composer.Arena):
    """Floor, lights, and physics options (2 ms, implicitfast, pyramidal cones, no noslip)."""

    def _build(self, name: str = "arena") -> None:
        super()._build(name=name)
        root = self.mjcf_model
        root.option.timestep = PHYSICS_TIMESTEP
        root.option.integrator = INTEGRATOR
        root.option.noslip_iterations = 0
        root.option.cone = "pyramidal"
        root.visual.quality.shadowsize = 2048
        # 16 slices / 4 stacks for cylinders and spheres (MuJoCo's 28 / 16 cost 3x the render
        # time of a 48x48 agent image on a software rasteriser; videos still look round)
        root.visual.quality.numslices = 16
        root.visual.quality.numstacks = 4
        root.visual.__getattr__("global").offwidth = 1280
        root.visual.__getattr__("global").offheight = 720
        root.asset.add("texture", name="grid", type="2d", builtin="checker", width=256,
                       height=256, rgb1=[0.82, 0.84, 0.86], rgb2=[0.74, 0.76, 0.78])
        root.asset.add("material", name="grid", texture="grid", texrepeat=[8, 8], reflectance=0)
        root.worldbody.add("geom", name="floor", type="plane", size=[3, 3, 0.1],
                           material="grid", contype=0, conaffinity=0, group=1)
        root.worldbody.add("light", name="top", pos=[0.5, 0, 3], dir=[0, 0, -1],
                           diffuse=[0.6, 0.6, 0.6], castshadow=True)
        root.worldbody.add("geom", name="pedestal", type="cylinder", size=[0.12, BASE_POS[2] / 2],
                           pos=[BASE_POS[0], BASE_POS[1], BASE_POS[2] / 2],
                           rgba=[0.3, 0.3, 0.35, 1], contype=0, conaffinity=0, group=1)
        # looks at the workspace in front of the arm (0.4, 0.05, 1.0) from the front right
        root.worldbody.add("camera", name="overview", pos=[1.25, -0.85, 1.55],
                           xyaxes=[0.727, 0.687, 0, -0.279, 0.295, 0.914], fovy=45)


class ContactForceMeter:
    """Net contact force between two sets of geoms, world frame, N.

    ``net_force(physics)`` sums, over active contacts with one geom in ``geoms_a`` and the other
    in ``geoms_b``, the contact force that the ``a`` side applies to the ``b`` side.
    """

    def __init__(self, physics, geoms_a, geoms_b) -> None:
        n = physics.model.ngeom
        self._in_a, self._in_b = np.zeros(n, bool), np.zeros(n, bool)
        self._in_a[np.asarray(physics.bind(geoms_a).element_id)] = True
        self._in_b[np.asarray(physics.bind(geoms_b).element_id)] = True
        self._m, self._d = physics.model.ptr, physics.data.ptr
        self._f6 = np.zeros(6)

    def net_force(self) -> np.ndarray:
        d = self._d
        total = np.zeros(3)
        if d.ncon == 0:
            return total
        contact = d.contact
        g1, g2 = contact.geom1, contact.geom2
        a_on_b = self._in_a[g1] & self._in_b[g2]
        relevant = a_on_b | (self._in_b[g1] & self._in_a[g2])
        if not relevant.any():
            return total
        frames = contact.frame
        for i in np.flatnonzero(relevant):
            mujoco.mj_contactForce(self._m, d, int(i), self._f6)
            # contact frame row 0 is the normal, from geom1 to geom2: frame^T f is the force
            # that geom1 applies to geom2
            f_world = self._f6[:3] @ frames[i].reshape(3, 3)
            total += f_world if a_on_b[i] else -f_world
        return total

    def any_contact(self) -> bool:
        d = self._d
        if d.ncon == 0:
            return False
        g1, g2 = d.contact.geom1, d.contact.geom2
        return bool(np.any((self._in_a[g1] & self._in_b[g2]) | (self._in_b[g1] & self._in_a[g2])))


class ControlledTask(composer.Task):
    """Base for the paper's tasks: one arm with a tool, an action space by name, and meters.

    Subclasses add their props in ``_build_scene``, initialise in ``_initialize_episode``,
    and define ``_reward`` (returning the total and a dict of named terms), ``_success`` and
    optionally ``_should_terminate``.

    Args:
        robot: ``panda`` or ``sawyer``.
        action_space: one of the eight action-space names.
        tool: the tool to mount (``closed_gripper``, ``wiping_tool``) or None.
        time_limit: episode length, s.
        terminate_on_joint_limit: end the episode (with the limit penalty) at a joint limit.
        action_space_options: options for the action space's config dataclass.
    """

    video_camera = "overview"  # the camera videos for people use by default

    def __init__(self, robot: str, action_space: str, tool: str | None, time_limit: float,
                 terminate_on_joint_limit: bool = True,
                 action_space_options: dict | None = None) -> None:
        self._arena = Arena()
        self._arm = Arm(robot=robot, tool=tool)
        self._arena.attach(self._arm).pos = BASE_POS
        self._space_name = action_space
        self._space_options = dict(action_space_options or {})
        self.time_limit = time_limit
        self.terminate_on_joint_limit = terminate_on_joint_limit
        self.set_timesteps(control_timestep=CONTROL_TIMESTEP, physics_timestep=PHYSICS_TIMESTEP)
        self.controller: ArmController | None = None
        self.meters = Meters()
        self.last_reward_terms: dict[str, float] = {}
        self._terms: dict[str, float] = {}
        self.step_force_max = 0.0
        self._collision_now = self._joint_limit_now = False
        self._build_scene()
        self._task_observables = self._make_observables()
        for obs in self._task_observables.values():
            obs.enabled = True

    # --- to specialise -------------------------------------------------------------------------
    def _build_scene(self) -> None:
        pass

    def _initialize_episode(self, physics, random_state) -> None:
        pass

    def _update(self, physics) -> None:
        """Task bookkeeping after each control step (before success and reward are read)."""

    def _reward(self, physics) -> tuple[float, dict[str, float]]:
        raise NotImplementedError

    def _success(self, physics) -> float:
        raise NotImplementedError

    def _should_terminate(self, physics) -> bool:
        return False

    def _extra_observables(self) -> dict:
        return {}

    def environment_geoms(self) -> list:
        """Geoms of the environment (not the robot) that contacts and forces are measured on."""
        robot = set(self._arm.mjcf_model.find_all("geom"))
        return [g for g in self._arena.mjcf_model.find_all("geom") if g not in robot]

    # --- composer API --------------------------------------------------------------------------
    @property
    def root_entity(self):
        return self._arena

    @property
    def arm(self) -> Arm:
        return self._arm

    @property
    def task_observables(self):
        return self._task_observables

    def after_compile(self, physics, random_state) -> None:
        self._arm.set_home(physics)
        physics.forward()
        self.controller = ArmController(physics, self._arm, self._space_name, N_SUBSTEPS,
                                        **self._space_options)
        self.ee_home = self.controller.home_state().ee_pos_world.copy()
        env_geoms = self.environment_geoms()
        robot_geoms = list(self._arm.mjcf_model.find_all("geom"))
        self._force_meter = ContactForceMeter(physics, robot_geoms, env_geoms)
        self._collision_meter = ContactForceMeter(physics, self._arm.collision_geoms, env_geoms)
        joints = physics.bind(self._arm.joints)
        self._joint_range = np.array(joints.range)

    def action_spec(self, physics):
        space = self.controller.space
        return specs.BoundedArray((space.dim,), np.float64, -1.0, 1.0,
                                  name=f"{space.name}: {space.describe_layout()}")

    def initialize_episode(self, physics, random_state) -> None:
        self._arm.set_home(physics)
        self._initialize_episode(physics, random_state)
        physics.forward()
        self.controller.reset()
        self.meters = Meters()
        self._joint_limit_now = False
        self.last_reward_terms = {}

    def before_step(self, physics, action, random_state) -> None:
        self._action = action = self.controller.space.validate(action)
        space = self.controller.space
        self._plan = lambda state: space.plan(action, state)  # once per step, not per substep
        self.step_force_max = 0.0
        self._warnings_before = self.controller.divergence_warnings()

    def control_substep(self, physics, k: int) -> None:
        """One physics step of the controller (called by :class:`ControlledEnvironment`)."""
        ctrl = self.controller
        ctrl.substep(k, self._plan)
        # MuJoCo resets an invalid state by itself, so checking once per control step suffices
        if k == ctrl.n_substeps - 1 and (ctrl.divergence_warnings() > self._warnings_before
                                         or not ctrl.state_is_finite()):
            self.meters.diverged = True
            raise control.PhysicsError("physics diverged (MuJoCo flagged a bad qpos/qvel/qacc)")
        m = self.meters
        m.energy += float(np.abs(ctrl.last_torque).sum()) * PHYSICS_TIMESTEP
        f = self._force_meter.net_force()
        force = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        m.force_sum += force
        m.force_samples += 1
        m.force_max = max(m.force_max, force)
        self.step_force_max = max(self.step_force_max, force)

    def after_step(self, physics, random_state) -> None:
        physics.forward()  # observations and rewards see the final state of this control step
        m = self.meters
        m.steps += 1
        q = physics.bind(self._arm.joints).qpos
        lo, hi = self._joint_range[:, 0], self._joint_range[:, 1]
        self._joint_limit_now = bool(np.any((q < lo + JOINT_LIMIT_MARGIN) |
                                            (q > hi - JOINT_LIMIT_MARGIN)))
        m.joint_limit_hits += int(self._joint_limit_now)
        self._collision_now = self._collision_meter.any_contact()
        m.collisions += int(self._collision_now)
        self._update(physics)
        m.success = float(self._success(physics))

    def get_reward(self, physics) -> float:
        total, terms = self._reward(physics)
        self.last_reward_terms = terms
        return float(total)

    def should_terminate_episode(self, physics) -> bool:
        if self.terminate_on_joint_limit and self._joint_limit_now:
            return True
        return self._should_terminate(physics)

    def get_discount(self, physics) -> float:
        return 0.0 if self.should_terminate_episode(physics) else 1.0

    # --- observables ---------------------------------------------------------------------------
    def _make_observables(self) -> dict:
        site = self._arm.ee_site

        def ee_pos(physics):  # task frame: base axes, origin at the tool's home position
            return physics.bind(site).xpos - self.ee_home

        def ee_quat(physics):
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, physics.bind(site).xmat)
            return quat if quat[0] >= 0 else -quat  # one hemisphere: q and -q are one rotation

        def ee_vel(physics):
            vel = np.empty(6)
            mujoco.mj_objectVelocity(physics.model.ptr, physics.data.ptr, mujoco.mjtObj.mjOBJ_SITE,
                                     physics.model.name2id(site.full_identifier, "site"), vel, 0)
            return np.concatenate((vel[3:], vel[:3]))  # [v; w], world-aligned = base-aligned

        obs = {"ee_pos": observable.Generic(ee_pos), "ee_quat": observable.Generic(ee_quat),
               "ee_vel": observable.Generic(ee_vel)}
        obs.update(self._extra_observables())
        return obs

    def episode_summary(self) -> dict:
        return self.meters.summary()


class ControlledEnvironment(composer.Environment):
    """A composer environment whose physics substep is the controller's split ``mj_step``.

    Divergence raises ``PhysicsError`` inside the substep; with
    ``raise_exception_on_physics_error=False`` (the default here) composer ends the episode with
    reward 0 and discount 0, and ``task.meters.diverged`` records it.
    """

    def __init__(self, task: ControlledTask, random_state=None, **kwargs) -> None:
        kwargs.setdefault("raise_exception_on_physics_error", False)
        kwargs.setdefault("strip_singleton_obs_buffer_dim", True)
        # all randomisation goes through physics.bind(...): no need to recompile the MJCF
        # (0.2 s) at every reset, composer's default
        kwargs.setdefault("recompile_mjcf_every_episode", False)
        super().__init__(task, time_limit=task.time_limit, random_state=random_state, **kwargs)
        self._substep_index = 0

    def step(self, action):
        self._substep_index = 0
        return super().step(action)

    def _substep(self, action) -> None:
        self._task.control_substep(self._physics, self._substep_index)
        self._substep_index += 1
        self._hooks.after_substep(self._physics_proxy, self._random_state)
