"""The sim-to-real stand-in ``panda_real``'s controller loop: a nominal dynamics model, encoder
and torque noise, actuation latency and a safety stop.

The real Panda of the paper (section V-C) ran the policy's impedance law on a controller whose
dynamics model (Franka's) is not the robot itself. The proxy reproduces that split:

* the **physics** is ``panda_real``'s MJCF: the datasheet torque limits as ctrlrange, link
  masses and inertias perturbed by +-15 % (seed 2019), joint damping and friction 4 x the
  Panda's (see :data:`vicesbook.robots.specs.PANDA_REAL` and ``Arm._apply_real_proxy``);
* the **controller** computes M(q), h(q, qdot), the Jacobian and Lambda from a copy of the
  compiled model with the *nominal* (the Panda's) masses and inertias, at joint readings with
  encoder noise (N(0, 2e-4 rad) on q, N(0, 5e-3 rad/s) on qdot), and saturates at the nominal
  Panda's torque limits (robosuite's 80 x 5, 12 x 2 N m with the ``paper`` profile; the
  datasheet's with a profile that asks for them); the motors then clip at the datasheet's
  87 x 4, 12 x 3 N m (ctrlrange);
* the torque computed at substep k is **applied at substep k + 2** (4 ms latency; a delay
  buffer filled with the gravity torque of the start state at each reset), plus Gaussian torque
  noise (0.2 N m on joints 1-4, 0.05 N m on joints 5-7);
* the **safety stop** (:meth:`RealProxyController.safety_check`, which the task calls with the
  contact force of every substep): when the force averaged over the last
  ``safety_stop_window`` (one 2 ms sample by default) exceeds ``safety_stop_force`` (the 40 N
  payload), :meth:`~RealProxyController.stop` replaces the impedance law by a brake: gravity
  compensation and joint damping of 10 N m s/rad; the task ends the episode at the end of that
  control step.

Only ``panda_real`` builds this controller (:func:`~vicesbook.control.build_controller`
picks it when the arm's spec has a ``real_proxy``); the simulated arms run
:class:`~vicesbook.control.loop.ArmController` unchanged. The noise is seeded per episode from
the task's random state (:meth:`~RealProxyController.begin_episode`), so an episode is
reproducible from its seed.
"""

from __future__ import annotations

import collections
import copy
from typing import Callable

import mujoco
import numpy as np

from vicesbook.control.action_spaces import N_SUBSTEPS
from vicesbook.control.loop import ArmController
from vicesbook.control.profile import resolve_profile
from vicesbook.control.state import RobotState, StateReader


def nominal_model(physics, arm) -> mujoco.MjModel:
    """A copy of the compiled model with the arm's links at their nominal (MJCF) masses and
    inertias: what the proxy's controller believes the robot to be."""
    model = copy.deepcopy(physics.model.ptr)
    for name, (mass, diag) in arm.nominal_inertials.items():
        body_id = int(physics.bind(arm.mjcf_model.find("body", name)).element_id)
        model.body_mass[body_id] = mass
        model.body_inertia[body_id] = diag
    return model


class RealProxyController(ArmController):
    """:class:`ArmController` for ``panda_real`` (see the module docstring). Same API; in
    addition ``last_commanded_torque`` (the law's output this substep, before the delay, the
    noise and the motors' clip), ``stopped`` and :meth:`stop`. Set ``torque_noise_std``,
    ``encoder_noise_std`` or ``velocity_noise_std`` to 0 on an instance to switch a noise off.
    ``safety_stop_window`` (s) may be changed on an instance too (a stop-rule study)."""

    has_safety_stop = True

    def __init__(self, physics, arm, action_space, n_substeps: int = N_SUBSTEPS, profile=None,
                 backend: str | None = None, **options) -> None:
        proxy = arm.spec.real_proxy
        if proxy is None:
            raise ValueError(f"{arm.name} is not a sim-to-real proxy arm")
        self.proxy = proxy
        profile = resolve_profile(profile)
        limits = (np.array(arm.spec.datasheet_torque_limits, dtype=float)
                  if profile.torque_limits == "datasheet" else arm.nominal_torque_limits)
        self._nominal_model = nominal_model(physics, arm)
        self._nominal_data = mujoco.MjData(self._nominal_model)
        joints = physics.bind(arm.joints)
        dofs, qpos = np.asarray(joints.dofadr), np.asarray(joints.qposadr)
        site_id = physics.model.name2id(arm.ee_site.full_identifier, "site")
        self._nominal_reader = StateReader(self._nominal_model, int(dofs[0]), int(qpos[0]),
                                           len(dofs), site_id, limits, with_jdot=profile.jdot)
        self._arm_qpos = slice(int(qpos[0]), int(qpos[0]) + len(dofs))
        self._arm_dofs = slice(int(dofs[0]), int(dofs[0]) + len(dofs))
        acts = physics.bind(arm.actuators)
        self.motor_limits = np.array(acts.ctrlrange)[:, 1].copy()  # the datasheet's
        self.latency_substeps = int(proxy.latency_substeps)
        self.torque_noise_std = np.asarray(proxy.torque_noise_std, dtype=float)
        self.encoder_noise_std = float(proxy.encoder_noise_std)
        self.velocity_noise_std = float(proxy.velocity_noise_std)
        self._rng = np.random.default_rng(proxy.mass_seed)
        self._delay = np.zeros((self.latency_substeps, len(dofs)))
        self.stopped = False
        self.safety_stop_force = float(proxy.safety_stop_force)  # N
        self.safety_stop_window = float(proxy.safety_stop_window)  # s
        self._stop_forces = collections.deque()
        super().__init__(physics, arm, action_space, n_substeps, profile=profile,
                         backend=backend, **options)
        self.last_commanded_torque = np.zeros(len(dofs))

    # --- sensing: the nominal model at noisy joint readings ----------------------------------
    def _sense(self, data: mujoco.MjData, noisy: bool = True) -> RobotState:
        m, nd = self._nominal_model, self._nominal_data
        nd.qpos[:] = data.qpos
        nd.qvel[:] = data.qvel
        n = self._delay.shape[1]
        if noisy and self.encoder_noise_std > 0:
            nd.qpos[self._arm_qpos] += self._rng.normal(0.0, self.encoder_noise_std, n)
        if noisy and self.velocity_noise_std > 0:
            nd.qvel[self._arm_dofs] += self._rng.normal(0.0, self.velocity_noise_std, n)
        mujoco.mj_kinematics(m, nd)
        mujoco.mj_comPos(m, nd)
        mujoco.mj_crb(m, nd)
        mujoco.mj_factorM(m, nd)
        mujoco.mj_comVel(m, nd)
        mujoco.mj_rne(m, nd, 0, nd.qfrc_bias)
        return self._nominal_reader.read(nd)

    def home_state(self) -> RobotState:
        data = self._data
        saved = (data.qpos.copy(), data.qvel.copy())
        self.arm.set_home(self.physics)
        mujoco.mj_forward(self._model, data)
        state = self._sense(data, noisy=False)
        data.qpos[:], data.qvel[:] = saved
        mujoco.mj_forward(self._model, data)
        return state

    def read_state(self) -> RobotState:
        mujoco.mj_forward(self._model, self._data)
        return self._sense(self._data)

    # --- episodes -----------------------------------------------------------------------------
    def reseed(self, seed: int) -> None:
        """Seed the encoder and torque noise (the task does it at each episode start)."""
        self._rng = np.random.default_rng(seed)

    def begin_episode(self, random_state) -> None:
        """Seed this episode's encoder and torque noise from the task's ``random_state``, then
        :meth:`reset`."""
        self.reseed(int(random_state.randint(2**31)))
        self.reset()

    def reset(self) -> None:
        self.stopped = False
        self._stop_forces.clear()
        state = self.read_state()
        self.space.reset(state)
        # the torque "in flight" at the start: the (nominal) gravity torque of the start state
        self._delay[:] = np.clip(state.bias, -state.torque_limit, state.torque_limit)

    def stop(self) -> None:
        """The safety stop: brake (gravity compensation + joint damping) from now on."""
        self.stopped = True

    def safety_check(self, force: float) -> bool:
        """Log one substep's contact force F (N); stop (and return True) when F averaged over the
        last ``safety_stop_window`` exceeds ``safety_stop_force`` (one sample: F itself)."""
        n = max(1, int(round(self.safety_stop_window / self._model.opt.timestep)))
        window = self._stop_forces
        if window.maxlen != n:
            window = self._stop_forces = collections.deque(window, maxlen=n)
        window.append(force)
        if sum(window) / n > self.safety_stop_force:
            self.stop()
            return True
        return False

    # --- the 500 Hz loop ------------------------------------------------------------------------
    def substep(self, k: int, plan: Callable[[RobotState], None] | None = None) -> RobotState:
        m, d = self._model, self._data
        mujoco.mj_step1(m, d)
        state = self._sense(d)
        if k == 0 and plan is not None:
            plan(state)
        if self.stopped:
            tau_cmd = np.clip(state.bias - self.proxy.brake_damping * state.qdot,
                              -state.torque_limit, state.torque_limit)
        else:
            tau_cmd = self.space.torque(k, state)
        if self.latency_substeps:
            applied = self._delay[0].copy()
            self._delay[:-1] = self._delay[1:]
            self._delay[-1] = tau_cmd
        else:
            applied = np.array(tau_cmd, dtype=float)
        if np.any(self.torque_noise_std > 0):
            applied = applied + self._rng.normal(0.0, 1.0, applied.size) * self.torque_noise_std
        applied = np.clip(applied, -self.motor_limits, self.motor_limits)
        d.ctrl[self._ctrl] = applied
        mujoco.mj_step2(m, d)
        self.last_state, self.last_torque = state, applied
        self.last_commanded_torque = np.array(tau_cmd, dtype=float)
        return state
