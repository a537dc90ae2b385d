"""The 500 Hz loop: one policy action -> 25 physics substeps of ``mj_step1 -> torque -> mj_step2``.

Splitting each substep at ``mj_step1`` gives the controller fresh kinematics, inertia factor and
bias forces for the current state at no extra cost (measured: the same speed as ``mj_step``), which dm_control's
``before_substep`` hook (called before a full ``mj_step``) cannot.
"""

from __future__ import annotations

from typing import Callable

import mujoco
import numpy as np
from dm_control import mjcf

from vicesbook.control import kernels
from vicesbook.control.action_spaces import N_SUBSTEPS, ActionSpace, make_action_space
from vicesbook.control.profile import ControllerProfile, resolve_profile
from vicesbook.control.state import RobotState, StateReader
from vicesbook.robots.arm import Arm, free_space_model

_DIVERGENCE_WARNINGS = (int(mujoco.mjtWarning.mjWARN_BADQPOS),
                        int(mujoco.mjtWarning.mjWARN_BADQVEL),
                        int(mujoco.mjtWarning.mjWARN_BADQACC))


class ArmController:
    """Runs one action space on one arm of a dm_control ``Physics``.

    Args:
        physics: the ``mjcf.Physics`` holding the arm.
        arm: the :class:`~vicesbook.robots.Arm` entity.
        action_space: an action-space name or instance.
        n_substeps: physics substeps per policy action (25: 2 ms physics, 50 ms actions).
        profile: the controller profile (``paper``, the default, ``vicesbook`` or a
            :class:`~vicesbook.control.profile.ControllerProfile`): Lambda form, Jdot, stiffness
            scale, joint-velocity gains and the torque limits the laws saturate at.
        backend: ``compiled`` (default with numba) or ``numpy`` (the reference law, to step
            through): see :mod:`vicesbook.control.kernels`.
        **options: action-space options (see the config dataclasses in ``action_spaces``).

    ``step(action)`` returns False when the physics diverged during the step (MuJoCo's bad-qacc
    warning fired, or a state became non-finite); the caller should end the episode.
    """

    # a safety stop that reads the contact force at every substep (the sim-to-real proxy's,
    # :class:`~vicesbook.control.real_proxy.RealProxyController`); none on a simulated arm
    has_safety_stop = False

    def __init__(self, physics, arm: Arm, action_space: str | ActionSpace,
                 n_substeps: int = N_SUBSTEPS,
                 profile: str | ControllerProfile | None = None, backend: str | None = None,
                 **options) -> None:
        self.physics = physics
        self.arm = arm
        self.profile = resolve_profile(profile)
        limits = (np.array(arm.spec.datasheet_torque_limits, dtype=float)
                  if self.profile.torque_limits == "datasheet" else arm.torque_limits)
        self.reader = StateReader.for_arm(physics, arm, limits, with_jdot=self.profile.jdot)
        self._model, self._data = physics.model.ptr, physics.data.ptr
        # live views into the MjData (its arrays never move): read at every control step
        self._warning_number = self._data.warning.number
        self._qpos_view, self._qvel_view = self._data.qpos, self._data.qvel
        acts = physics.bind(arm.actuators)
        self._ctrl = slice(int(acts.element_id[0]), int(acts.element_id[-1]) + 1)
        if self._ctrl.stop - self._ctrl.start != len(arm.actuators):
            raise ValueError("the arm's actuators must be contiguous")
        self.n_substeps = n_substeps
        if isinstance(action_space, ActionSpace):
            if options:
                raise ValueError("options apply only when the action space is given by name")
            if action_space.profile != self.profile:
                raise ValueError(f"the action space was built with profile "
                                 f"{action_space.profile.name!r}, the controller with "
                                 f"{self.profile.name!r}")
            self.space = action_space
        else:
            self.space = make_action_space(action_space, self.home_state(), n_substeps,
                                           profile=self.profile, backend=backend, **options)
        self._last_state: RobotState | None = None
        self._last_period = None  # a CompiledPeriod whose last substep is the latest
        self._period = False  # the compiled period of substeps(), built on first use
        # substeps() runs as one compiled call where it can; False: the Python loop of substep()
        self.use_compiled_period = True
        self.last_torque = np.zeros(len(arm.actuators))

    @property
    def model(self) -> mujoco.MjModel:
        """The compiled model the controller steps (``physics.model.ptr``)."""
        return self._model

    @property
    def data(self) -> mujoco.MjData:
        """The data the controller steps (``physics.data.ptr``)."""
        return self._data

    @property
    def ctrl_slice(self) -> slice:
        """The arm's motors in ``data.ctrl``."""
        return self._ctrl

    def finish_period(self, period) -> None:
        """Called by a compiled period after its substeps: its last torque becomes
        ``last_torque`` and its last state ``last_state`` (read from the kernel's buffers when
        asked for)."""
        self.last_torque = period.record.torque[-1].copy()
        self._last_state, self._last_period = None, period

    @property
    def last_state(self) -> RobotState | None:
        """The snapshot the last torque (``last_torque``) was computed from."""
        if self._last_state is None and self._last_period is not None:
            self._last_state = self._last_period.last_state()
        return self._last_state

    @last_state.setter
    def last_state(self, state: RobotState | None) -> None:
        self._last_state, self._last_period = state, None

    def compiled_period(self, meters=(), record_geoms=(), contact_torque_lever: float = 0.05,
                        dt: float | None = None):
        """A :class:`~vicesbook.control.period.CompiledPeriod` of this controller: a control
        period (``plan`` + n substeps + meters) as one compiled call; None where the action
        space's backend is ``numpy``, numba is missing, or a subclass redefines the substep or the
        action space's ``torque`` (then use :meth:`substeps`). ``dt``: the meters' time step, s
        (default: the model's)."""
        from vicesbook.control.period import AVAILABLE, CompiledPeriod
        if (self.space.backend != "compiled" or not AVAILABLE
                or type(self).substep is not ArmController.substep  # e.g. the real proxy's
                or not self.space.has_kernel_law()):
            return None
        return CompiledPeriod(self, meters, record_geoms, contact_torque_lever, dt)

    def home_state(self) -> RobotState:
        """The state at the arm's nominal configuration, at rest (restores the current state)."""
        data = self._data
        saved = (data.qpos.copy(), data.qvel.copy())
        self.arm.set_home(self.physics)
        mujoco.mj_forward(self._model, data)
        state = self.reader.read(data)
        data.qpos[:], data.qvel[:] = saved
        mujoco.mj_forward(self._model, data)
        return state

    def read_state(self) -> RobotState:
        """A snapshot of the current state (runs ``mj_forward``; not for the inner loop)."""
        mujoco.mj_forward(self._model, self._data)
        return self.reader.read(self._data)

    def reset(self) -> None:
        """Start an episode from the current physics state: targets = current pose."""
        self.space.reset(self.read_state())

    def begin_episode(self, random_state) -> None:
        """:meth:`reset`, at the start of a task's episode; ``random_state`` (the episode's
        ``numpy.random.RandomState``) is for controllers with noise of their own (the sim-to-real
        proxy draws its noise seed from it; this one draws nothing)."""
        self.reset()

    def step(self, action) -> bool:
        """Apply one policy action over ``n_substeps`` physics steps. Returns ``ok``."""
        action = self.space.validate(action)
        return self.substeps(lambda state: self.space.plan(action, state))

    def substeps(self, plan: Callable[[RobotState], None]) -> bool:
        """Run one control period: ``plan(state)`` at the first substep, then the 500 Hz loop.

        ``plan`` sets the action space's targets, e.g. ``space.plan(action, state)`` or an
        absolute ``space.set_goal(...)``. Returns False when the physics diverged. Runs as one
        compiled call (:mod:`vicesbook.control.period`) where it can, with the torques and states
        of the Python loop of :meth:`substep` to 1e-9; ``use_compiled_period = False`` or
        ``backend="numpy"`` keeps that loop, to step through.
        """
        warnings_before = self.divergence_warnings()
        period = self._free_period()
        if period is not None and period.has_headroom():  # one compiled call, same physics
            period.run(plan)
        else:
            for k in range(self.n_substeps):
                self.substep(k, plan)
        return self.divergence_warnings() == warnings_before and self.state_is_finite()

    def _free_period(self):
        """The compiled period (no meters) that :meth:`substeps` uses, built on first use; None
        for the reference loop (``use_compiled_period = False``, ``backend="numpy"``, a subclass
        that redefines ``substep``)."""
        if not self.use_compiled_period:
            return None
        if self._period is False:
            self._period = self.compiled_period()
        return self._period

    def substep(self, k: int, plan: Callable[[RobotState], None] | None = None) -> RobotState:
        """One 2 ms physics step: ``mj_step1 -> [plan at k = 0] -> torque -> mj_step2``.

        Returns the snapshot the torque was computed from; the torque itself is kept in
        ``last_torque`` (N m, after saturation).
        """
        m, d = self._model, self._data
        mujoco.mj_step1(m, d)
        state = self.reader.read(d)
        if k == 0 and plan is not None:
            plan(state)
        tau = self.space.torque(k, state)
        d.ctrl[self._ctrl] = tau
        mujoco.mj_step2(m, d)
        self.last_state, self.last_torque = state, tau
        return state

    def divergence_warnings(self) -> int:
        """How often MuJoCo has flagged a bad qpos / qvel / qacc (it then resets the state)."""
        n, (a, b, c) = self._warning_number, _DIVERGENCE_WARNINGS
        return int(n[a]) + int(n[b]) + int(n[c])

    def state_is_finite(self) -> bool:
        return bool(kernels.all_finite(self._qpos_view, self._qvel_view))

def free_space_controller(robot: str = "panda", action_space: str = "vices",
                          tool: str | None = None,
                          profile: str | ControllerProfile | None = None,
                          backend: str | None = None, **options) -> ArmController:
    """An :class:`ArmController` for an arm alone in free space, at rest at its home pose
    (``profile``: ``paper``, the default, or ``vicesbook``; see :mod:`vicesbook.control.profile`)."""
    arm, root = free_space_model(robot, tool)
    physics = mjcf.Physics.from_mjcf_model(root)
    arm.set_home(physics)
    controller = ArmController(physics, arm, action_space, profile=profile, backend=backend,
                               **options)
    controller.reset()
    return controller
