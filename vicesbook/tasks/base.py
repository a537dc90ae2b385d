"""The controlled task every paper task derives from: arm, tool, action space at 500 Hz, meters.

Timing (paper, section V): the policy acts every 50 ms (20 Hz); the physics steps every 2 ms; the
action space's controller runs at every physics step between ``mj_step1`` and ``mj_step2`` (fresh
kinematics), which :class:`~vicesbook.tasks.environment.ControlledEnvironment` arranges.
By default the whole control step (25 substeps, the law, the meters below) runs as one compiled
call, :meth:`ControlledTask.control_period` (:mod:`vicesbook.control.period`);
:meth:`ControlledTask.control_substep`, one Python call per substep, is the reference it equals
to 1e-9 (``env.uses_compiled_period = False`` or ``backend="numpy"`` selects it).

Every task reports the meters of :mod:`vicesbook.tasks.meters` (``task.meters``, reset each
episode: energy, contact force, joint-limit hits, collisions, divergence, success) and the
current control step's (``task.step_meters``; ``task.step_record()`` for code outside the task).

Observations are expressed in the *task frame*: the robot base's axes, with the origin at the
tool's nominal (home) position. Orientation is observed as ``ee_ori``, the first two columns of
``R R_home^T`` (the rotation from the tool's home orientation, world axes): identity
``(1, 0, 0, 0, 1, 0)`` at home, and continuous everywhere, unlike a quaternion, whose
``w >= 0`` sign convention flips right where a downward-pointing tool sits (``w ~ 0``). The
paper uses the robot frame; shifting its origin to the home tool position makes the same
situation read the same numbers on every arm (the Panda's and the Sawyer's home tool positions
differ by 16 cm in y and 7 cm in z), which zero-shot transfer between arms needs.

Every episode starts from the home pose plus Gaussian joint noise (``start_noise``, 0.02 rad by
default); each task states what it does with it.
"""

from __future__ import annotations

import mujoco
import numpy as np
from dm_control import composer
from dm_control.composer.observation import observable
from dm_control.rl import control
from dm_env import specs

from vicesbook.constants import CONTACT_TORQUE_LEVER
from vicesbook.control.action_spaces import N_SUBSTEPS
from vicesbook.control import build_controller
from vicesbook.control.loop import ArmController
from vicesbook.control.profile import ControllerProfile, resolve_profile
from vicesbook.robots.arm import PHYSICS_TIMESTEP, Arm
from vicesbook.tasks.arena import BASE_POS, Arena
from vicesbook.tasks.meters import ContactForceMeter, Meters, ProxyMeters, StepMeters, StepRecord

CONTROL_TIMESTEP = 0.05  # s, 20 Hz policy (paper, section V)
# rad: closer than this to a joint's range end counts as a limit hit (the paper_text settings;
# the lineage settings use 0.1, see vicesbook.tasks.settings)
JOINT_LIMIT_MARGIN = 0.01
START_NOISE = 0.02  # rad: joint noise of the start pose (robosuite's default initialisation noise)


def joint_observables(arm) -> dict:
    """``joint_pos`` (rad) and ``joint_vel`` (rad/s) of the arm's joints: the sensitivity-check
    option ``joint_observations=True`` of every task (the paper observes only the end effector,
    so a joint-space agent cannot see its own joint limits, which end door and wiping episodes)."""
    joints = arm.joints
    return {"joint_pos": observable.Generic(lambda physics: physics.bind(joints).qpos.copy()),
            "joint_vel": observable.Generic(lambda physics: physics.bind(joints).qvel.copy())}


class ControlledTask(composer.Task):
    """Base for the paper's tasks: one arm with a tool, an action space by name, and meters.

    Subclasses add their props in ``_build_scene``, initialise in ``_initialize_episode``,
    and define ``_reward`` (returning the total and a dict of named terms), ``_success`` and
    optionally ``_should_terminate``.

    Args:
        robot: an arm name of ``vicesbook.robots.ARMS`` (``panda``, ``sawyer``, ``iiwa``, ``ur5e``,
            ``kinova3``, ``jaco``, ``xarm7``).
        action_space: one of the eight action-space names.
        tool: the tool to mount (``closed_gripper``, ``wiping_tool``) or None.
        time_limit: episode length, s; None (each task's default) takes the settings'
            ``horizon_steps`` x the 0.05 s control step (paper_text: path following and door
            200 steps = 10 s, wiping 300 = 15 s; lineage 1024 = 51.2 s).
        terminate_on_joint_limit: end the episode (with the limit penalty) at a joint limit.
        action_space_options: options for the action space's config dataclass.
        profile: the controller profile, ``paper`` (default), ``vicesbook`` or a
            :class:`~vicesbook.control.profile.ControllerProfile` (see that module).
        start_noise: standard deviation of the Gaussian noise added to every arm joint of the
            home pose at each reset, rad (``START_NOISE`` = 0.02, robosuite's default
            initialisation noise; 0 turns it off). Tasks may then adjust the pose (see each).
    """

    video_camera = "overview"  # the camera videos for people use by default
    # reward of a step whose physics diverged (negated): each task sets it to at least its
    # harshest termination penalty, so that diverging never costs less than failing
    DIVERGENCE_PENALTY: float = 0.0

    # the settings object of the task (vicesbook.tasks.settings); subclasses set it before
    # calling this __init__; the default is the paper_text preset's shared fields
    settings = None
    # an arm-link contact ends the episode (wiping; the lineage door)
    terminate_on_collision = False

    def __init__(self, robot: str, action_space: str, tool: str | None,
                 time_limit: float | None = None,
                 terminate_on_joint_limit: bool = True,
                 action_space_options: dict | None = None,
                 profile: str | ControllerProfile | None = None,
                 start_noise: float = START_NOISE) -> None:
        if not (np.isfinite(start_noise) and start_noise >= 0):
            raise ValueError(f"start_noise must be a finite standard deviation >= 0 rad, "
                             f"got {start_noise!r}")
        self.profile = resolve_profile(profile)
        if self.settings is None:
            from vicesbook.tasks.settings import _Settings
            self.settings = _Settings(name="paper_text")
        if time_limit is None:
            horizon = getattr(self.settings, "horizon_steps", None)
            if horizon is None:
                raise ValueError(f"time_limit is None and the {self.settings.name} settings "
                                 f"({type(self.settings).__name__}) have no horizon_steps; "
                                 f"pass time_limit in s")
            time_limit = horizon * CONTROL_TIMESTEP
        if not (np.isfinite(time_limit) and time_limit > 0):
            raise ValueError(f"time_limit must be a finite episode length > 0 s (None: the "
                             f"settings' horizon), got {time_limit!r}")
        self.joint_limit_margin = float(self.settings.joint_limit_margin)
        self.start_noise = float(start_noise)
        self._arena = Arena()
        self._arm = Arm(robot=robot, tool=tool)
        self._arena.attach(self._arm).pos = BASE_POS
        # the sim-to-real proxy (panda_real) counts its safety stops too
        self._meters_class = Meters if self._arm.spec.real_proxy is None else ProxyMeters
        self._stop_window = None  # set_safety_stop_window's, for every controller built here
        self._space_name = action_space
        self._space_options = dict(action_space_options or {})
        self.time_limit = time_limit
        self.terminate_on_joint_limit = terminate_on_joint_limit
        self.set_timesteps(control_timestep=CONTROL_TIMESTEP, physics_timestep=PHYSICS_TIMESTEP)
        self.controller: ArmController | None = None
        self._compiled_period = None
        self._period_built = self._period_diverged = False
        self.meters = self._meters_class()
        self.step_meters = StepMeters(N_SUBSTEPS)
        self.last_reward_terms: dict[str, float] = {}
        self._terms: dict[str, float] = {}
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

    def _period_meters(self) -> list:
        """Extra :class:`ContactForceMeter` s the compiled period measures at every substep
        (their forces are ``record.force[1:]``), for tasks with per-substep logic (see
        ``_after_period``)."""
        return []

    def _period_geoms(self) -> list[int]:
        """Geom ids whose pose the compiled period records at every substep."""
        return []

    def _after_period(self, physics, record, substeps: int) -> None:
        """The task's per-substep logic of ``control_substep`` over a compiled period's record
        (substeps ``0..substeps-1``). A task that overrides ``control_substep`` must override
        this too, or it runs on the reference loop."""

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
        self.controller = build_controller(physics, self._arm, self._space_name, N_SUBSTEPS,
                                           profile=self.profile, **self._space_options)
        if self._stop_window is not None:
            self.controller.safety_stop_window = self._stop_window
        r = self.controller.reader
        d = physics.data.ptr
        # live views of this physics' tool site and arm joints (MjData's arrays never move), read
        # by the observables and after_step at every control step instead of physics.bind(...)
        self._site_xpos, self._site_xmat = d.site_xpos[r.site_id], d.site_xmat[r.site_id]
        self._arm_qpos = d.qpos[r.qpos]
        self._mj = (physics.model.ptr, d, d.warning.number)  # for _forward
        home = self.controller.home_state()
        self.ee_home = home.ee_pos_world.copy()
        self.ee_home_quat = home.ee_quat_world.copy()
        home_rot = np.empty(9)
        mujoco.mju_quat2Mat(home_rot, self.ee_home_quat)
        self._ee_home_rot = home_rot.reshape(3, 3)
        env_geoms = self.environment_geoms()
        robot_geoms = list(self._arm.mjcf_model.find_all("geom"))
        self._force_meter = ContactForceMeter(physics, robot_geoms, env_geoms)
        self._collision_meter = ContactForceMeter(physics, self._arm.collision_geoms, env_geoms)
        self._compiled_period = None  # built on first use, after the subclasses' after_compile
        self._period_built = False
        self._period_diverged = False
        joints = physics.bind(self._arm.joints)
        self._joint_range = np.array(joints.range)
        self.step_meters = StepMeters(self.controller.n_substeps)

    def action_spec(self, physics):
        space = self.controller.space
        return specs.BoundedArray((space.dim,), np.float64, -1.0, 1.0,
                                  name=f"{space.name}: {space.describe_layout()}")

    def initialize_episode(self, physics, random_state) -> None:
        self._arm.set_home(physics)
        if self.start_noise > 0:  # q = q_home + N(0, start_noise^2), inside the joint ranges
            joints = physics.bind(self._arm.joints)
            lo, hi = self._joint_range[:, 0], self._joint_range[:, 1]
            noise = random_state.normal(0.0, self.start_noise, size=lo.size)
            joints.qpos = np.clip(joints.qpos + noise, lo + JOINT_LIMIT_MARGIN,
                                  hi - JOINT_LIMIT_MARGIN)
        self._initialize_episode(physics, random_state)
        physics.forward()
        self.controller.begin_episode(random_state)
        self.meters = self._meters_class()
        self._joint_limit_now = False
        self.last_reward_terms = {}

    def before_step(self, physics, action, random_state) -> None:
        self._action = action = self.controller.space.validate(action)
        space = self.controller.space
        self._plan = lambda state: space.plan(action, state)  # once per step, not per substep
        self.step_meters.force_max = 0.0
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
        if k == 0:  # the step's accumulators (read by the tasks' rewards in after_step)
            self.step_meters.begin(m.energy)
        tau, state = ctrl.last_torque, ctrl.last_state
        force = self._force_meter.measure()[0]
        m.add_substep(tau, state.bias, force)
        self.step_meters.add_substep(k, state.ee_pos_world, force)  # where the tool was
        # the sim-to-real proxy: its safety stop reads every force sample (and ends the episode)
        if ctrl.has_safety_stop and not m.safety_stops and ctrl.safety_check(force):
            m.safety_stops = 1

    def set_safety_stop_window(self, seconds: float) -> None:
        """The sim-to-real proxy's safety stop reads the contact force averaged over the last
        ``seconds`` (see :class:`~vicesbook.control.real_proxy.RealProxyController`), from now
        on and in every controller this task builds later (composer compiles the physics again,
        and the task builds a new controller, at an environment's first reset)."""
        if not self.controller.has_safety_stop:
            raise ValueError(f"a safety-stop window needs the sim-to-real proxy (robot "
                             f"'panda_real'); {self._arm.name!r} has no safety stop")
        if not (np.isfinite(seconds) and seconds > 0):
            raise ValueError(f"the safety-stop window must be > 0 s, got {seconds!r}")
        self._stop_window = float(seconds)
        self.controller.safety_stop_window = self._stop_window

    @property
    def compiled_period(self):
        """The :class:`~vicesbook.control.period.CompiledPeriod` this task's control steps use, or
        None: the reference loop runs where the action space's backend is ``numpy``, for the
        real proxy, and wherever per-substep code the kernel does not know of is defined: a
        subclass whose ``control_substep`` has no matching ``_after_period``, an action space
        that redefines ``torque``, a force meter that redefines ``measure``."""
        if not self._period_built:
            # meter 0 is the robot-environment force meter, then the task's own (_period_meters)
            meters = [self._force_meter] + self._period_meters()
            mro = type(self).__mro__
            sub = next(c for c in mro if "control_substep" in vars(c))
            after = next(c for c in mro if "_after_period" in vars(c))
            if issubclass(after, sub) and all(type(mt).measure is ContactForceMeter.measure
                                              for mt in meters):
                self._compiled_period = self.controller.compiled_period(
                    [(mt.in_a, mt.in_b) for mt in meters], self._period_geoms(),
                    CONTACT_TORQUE_LEVER, PHYSICS_TIMESTEP)
            self._period_built = True
        return self._compiled_period

    def control_period(self, physics) -> None:
        """The whole control step as one compiled period: the same physics, torques and meters as
        ``control_substep`` for k = 0..n-1 (tests: ``tests/test_period.py``). A divergence is
        raised by :meth:`end_period`, at the step's last substep, as on the reference loop."""
        ctrl = self.controller
        record = self._compiled_period.run(self._plan)
        n = ctrl.n_substeps
        diverged = (ctrl.divergence_warnings() > self._warnings_before
                    or not ctrl.state_is_finite())
        upto = n - 1 if diverged else n  # the reference stops before the last substep's meters
        m = self.meters
        start = m.energy
        forces = record.force[0, :upto]
        m.add_period(record.energy[:upto], forces)
        self.step_meters.set_period(start, record.ee_pos[:upto], forces)
        self._after_period(physics, record, upto)
        self._period_diverged = diverged

    def end_period(self) -> None:
        """Called at a compiled step's last substep: raise the divergence it found, if any."""
        if self._period_diverged:
            self._period_diverged = False
            self.meters.diverged = True
            raise control.PhysicsError("physics diverged (MuJoCo flagged a bad qpos/qvel/qacc)")

    def _forward(self, physics) -> None:
        """``physics.forward()``, without dm_control's bookkeeping around ``mj_forward`` where
        it has nothing to do. A physics marked dirty (state written through ``physics.bind``
        since the last forward) goes through ``physics.forward()``, which clears the mark. A
        forward that raises a MuJoCo warning counter is undone (the counters) and repeated by
        ``physics.forward()``, which reports it as it always has: it raises ``PhysicsError``,
        or logs inside ``physics.suppress_physics_errors()`` (MuJoCo then prints its warning
        text a second time). The repeat sees the same state, so MuJoCo 4 flags the same; should
        a MuJoCo flag nothing the second time, the warning is raised here, not lost."""
        if physics.is_dirty:
            physics.forward()
            return
        model, data, warnings = self._mj
        before = warnings.copy()
        mujoco.mj_forward(model, data)
        if (warnings > before).any():
            flagged = warnings.copy()
            warnings[:] = before
            physics.forward()
            if not (warnings > before).any():
                warnings[:] = flagged
                names = [name for name, w in mujoco.mjtWarning.__members__.items()
                         if flagged[int(w)] > before[int(w)]]
                raise control.PhysicsError(f"MuJoCo flagged {', '.join(names)} in the step's "
                                           f"final forward, and not when it was repeated")

    def after_step(self, physics, random_state) -> None:
        self._forward(physics)  # observations and rewards see the final state of this step
        m = self.meters
        m.steps += 1
        if m.diverged:  # MuJoCo has reset the state: nothing to score; a divergence is a failure
            m.success = 0.0
            self._terms = {}
            return
        q = self._arm_qpos
        lo, hi = self._joint_range[:, 0], self._joint_range[:, 1]
        margin = self.joint_limit_margin
        self._joint_limit_now = bool(np.any((q < lo + margin) | (q > hi - margin)))
        m.joint_limit_hits += int(self._joint_limit_now)
        self._collision_now = self._collision_meter.any_contact()
        m.collisions += int(self._collision_now)
        self._update(physics)
        m.success = float(self._success(physics))
        if self.settings.unsafe_success == "zero" and self.unsafe_stop_now():
            m.success = 0.0  # an episode a joint limit or a collision ends scores nothing

    def unsafe_stop_now(self) -> bool:
        """Whether this control step ends the episode for safety: a joint limit (where it
        terminates) or an arm-link contact (where it terminates)."""
        return bool((self.terminate_on_joint_limit and self._joint_limit_now)
                    or (self.terminate_on_collision and self._collision_now))

    def divergence_penalty(self) -> float:
        """The (positive) penalty of a diverging step; see ``DIVERGENCE_PENALTY``."""
        return float(self.DIVERGENCE_PENALTY)

    def get_reward(self, physics) -> float:
        total, terms = self._reward(physics)
        self.last_reward_terms = terms
        return float(total)

    def should_terminate_episode(self, physics) -> bool:
        if self.terminate_on_joint_limit and self._joint_limit_now:
            return True
        if getattr(self.meters, "safety_stops", 0):  # the sim-to-real proxy's safety stop
            return True
        return self._should_terminate(physics)

    def get_discount(self, physics) -> float:
        return 0.0 if self.should_terminate_episode(physics) else 1.0

    # --- observables ---------------------------------------------------------------------------
    def _make_observables(self) -> dict:
        # the tool site's pose is read from after_compile's views of the task's physics

        def ee_pos(physics):  # task frame: base axes, origin at the tool's home position
            if physics.is_dirty:  # state written through bind: forward first, as bind's read does
                physics.forward()
            return self._site_xpos - self.ee_home

        def ee_ori(physics):  # R R_home^T, first two columns: identity at home, continuous
            if physics.is_dirty:
                physics.forward()
            rel = self._site_xmat.reshape(3, 3) @ self._ee_home_rot.T
            return np.concatenate((rel[:, 0], rel[:, 1]))

        def ee_vel(physics):
            vel = np.empty(6)
            mujoco.mj_objectVelocity(physics.model.ptr, physics.data.ptr, mujoco.mjtObj.mjOBJ_SITE,
                                     self.controller.reader.site_id, vel, 0)
            return np.concatenate((vel[3:], vel[:3]))  # [v; w], world-aligned = base-aligned

        obs = {"ee_pos": observable.Generic(ee_pos), "ee_ori": observable.Generic(ee_ori),
               "ee_vel": observable.Generic(ee_vel)}
        obs.update(self._extra_observables())
        return obs

    def episode_summary(self) -> dict:
        return self.meters.summary()

    def step_record(self) -> StepRecord:
        """The last control step (see :class:`~vicesbook.tasks.meters.StepRecord`)."""
        s, m = self.step_meters, self.meters
        return StepRecord(step=m.steps, reward_terms=dict(self.last_reward_terms),
                          success=float(m.success), energy=float(m.energy - s.start_energy),
                          force_max=float(s.force_max), force_excess=float(s.force_excess),
                          force_over=float(s.force_over), contact_substeps=int(s.contact_substeps),
                          ee_pos=s.ee_pos.copy(), safety_stop=bool(getattr(m, "safety_stops", 0)),
                          diverged=bool(m.diverged))

    def contact_net_force(self) -> np.ndarray:
        """The net contact force that the robot applies to the environment now, world frame, N
        (a vector: opposing contacts cancel; the meters' F sums magnitudes instead)."""
        return self._force_meter.net_force()
