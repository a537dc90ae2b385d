"""The paper's eight action spaces: named action fields -> physical targets and gains -> torques.

Policies act in ``[-1, 1]^dim`` at 20 Hz. Each :class:`ActionSpace` names the slices of the action
(:class:`Field`: name, size, physical range, unit, linear or log scale), maps them to physical
targets and gains, interpolates those linearly over the physics substeps between two actions, and
at every substep turns them into joint torques with a pure control law from
:mod:`vicesbook.control.joint` or :mod:`vicesbook.control.operational`.

Action entries outside ``[-1, 1]`` are clipped to it (a Gaussian policy samples beyond the box);
a wrong shape, NaN or inf raises. Pose deltas are relative to the *measured* pose when the action
arrives (``p_goal = p + dp``, ``R_goal = exp([dr]x) R``, ``q_goal = q + dq``), as in the paper
("the difference between current and desired position can be used as action space").

The stiffness presets (all critically damped, zeta = 1, kd = 2 sqrt(kp)):

=========== ========================= ==========================================================
name        kp (position, orientation) why
=========== ========================= ==========================================================
ee_low      10 1/s^2                  the bottom of VICES's stiffness range
ee_medium   150 1/s^2                 VICES's initial stiffness in the paper's lineage config
                                      (and, with the ``paper`` profile's linear stiffness scale,
                                      about VICES's zero action: 155)
ee_high     300 1/s^2                 the top of VICES's stiffness range
=========== ========================= ==========================================================

Because the law is scaled by Lambda, kp is an acceleration per metre (per radian): the
closed loop is ``xddot = kp e - kd xdot`` on every axis, on every robot (exactly with the full
Lambda, approximately with the paper's decoupled one). The presets sit inside VICES's range, so
a VICES policy can reproduce each of them exactly and the comparison isolates "fixed" against
"variable". The force for a 5 cm error is ``Lambda kp 0.05 m``: a few newtons at ee_low, tens at
ee_medium (see notebook 01 for Lambda's values on each robot).

How the laws are completed (Lambda form, Jdot qdot, stiffness scale of the variable spaces,
joint-velocity gains, torque limits) is a :class:`~vicesbook.control.profile.ControllerProfile`:
``paper`` (default) or ``vicesbook``; every space takes ``profile=``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from vicesbook.control import joint, kernels, operational
from vicesbook.control.fields import Field, FieldLayout
from vicesbook.control.interpolation import linear_schedule, rotate_quat, slerp_schedule
from vicesbook.control.profile import (LINEAGE_JOINT_VELOCITY_KV, ControllerProfile,
                                       lineage_per_joint, resolve_profile)
from vicesbook.control.state import RobotState

# the VICES lineage's per-joint numbers for 7-joint arms (a 6-joint arm gets them mapped by joint
# role: vicesbook.control.profile.lineage_per_joint)
LINEAGE_TORQUE_FRACTION = (0.5, 0.5, 0.5, 0.2, 0.2, 0.1, 0.1)
LINEAGE_JOINT_KP_MIN = (10.0, 10.0, 10.0, 10.0, 10.0, 1.0, 1.0)  # 1/s^2
LINEAGE_JOINT_KP_MAX = (100.0, 100.0, 100.0, 100.0, 50.0, 30.0, 10.0)  # 1/s^2

N_SUBSTEPS = 25  # physics steps of 2 ms per 50 ms (20 Hz) policy step, paper section V


def _check_config(cls, overrides: dict):
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(unknown)} for {cls.__name__}; "
                         f"valid options: {', '.join(names)}")
    return cls(**overrides)


def _row(x, n: int) -> np.ndarray:
    """``x`` (a scalar or an (n,) array) as a contiguous float (n,) row, for the compiled
    schedules (numpy broadcasts a scalar gain by itself)."""
    if (type(x) is np.ndarray and x.shape == (n,) and x.dtype == np.float64
            and x.flags.c_contiguous):
        return x  # the usual case, at no cost
    return np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), (n,)))


class KernelArguments(NamedTuple):
    """An action space's law as the compiled period's kernel reads it, for the current control
    step (set by the space's last ``plan``): :meth:`ActionSpace.kernel_arguments`.

    ``law``: 0 joint torque, 1 joint velocity, 2 joint impedance (position), 3 end-effector
    impedance. Per-substep rows (``n_substeps`` of them): ``target`` (tau, N m; qdot, rad/s; or
    q, rad), ``kp`` and ``kd`` (joint or end-effector gains), ``pos`` and ``quat`` (the
    end-effector goal). ``kv``: the joint-velocity gains. ``posture_*``: the end-effector law's
    null-space posture (``posture_on`` False: none); ``form_code``: its Lambda form
    (``kernels.FORM_CODES``). A law ignores the entries it does not use (placeholders of the
    right type: the kernel is compiled once for every space)."""

    law: int
    target: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    kv: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    posture_q0: np.ndarray
    posture_kp: float
    posture_kd: float
    posture_on: bool
    form_code: int


class ActionSpace(FieldLayout):
    """Base class. Subclasses define ``name``, ``fields`` and the plan / torque methods (the
    action vector's layout, checks and decoding: :class:`~vicesbook.control.fields.FieldLayout`).

    Life cycle: ``reset(state)`` at the start of an episode; then per policy step
    ``plan(action, state)`` once (substep 0), and ``torque(k, state)`` at every substep
    ``k = 0..n_substeps-1``.
    """

    name: ClassVar[str]
    fields: tuple[Field, ...]

    def __init__(self, home: RobotState, n_substeps: int = N_SUBSTEPS,
                 interpolate: bool = True,
                 profile: str | ControllerProfile | None = None,
                 backend: str | None = None) -> None:
        if n_substeps < 1:
            raise ValueError(f"n_substeps must be >= 1, got {n_substeps}")
        self.profile = resolve_profile(profile)
        self.backend = kernels.check_backend(backend or kernels.default_backend())
        self.n_substeps = n_substeps
        self.n_joints = home.q.size
        self.home = home
        self.interpolate = interpolate

    def _schedule(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """Per-substep rows from ``start`` to ``end``: linear (the paper), or, with
        ``interpolate=False``, a zero-order hold that jumps to ``end`` at once (for comparison)."""
        if self.interpolate:
            return linear_schedule(start, end, self.n_substeps)
        return np.tile(np.asarray(end, dtype=float), (self.n_substeps,) + (1,) * np.ndim(end))

    # --- control ------------------------------------------------------------------------------
    def reset(self, state: RobotState) -> None:
        raise NotImplementedError

    def plan(self, action, state: RobotState) -> None:
        raise NotImplementedError

    def torque(self, k: int, state: RobotState) -> np.ndarray:
        raise NotImplementedError

    # --- the compiled period's view -------------------------------------------------------------
    def kernel_arguments(self) -> KernelArguments:
        """This control step's law for the compiled kernel (see :class:`KernelArguments`)."""
        raise ValueError(f"no compiled law for action space {self.name!r}; use backend='numpy'")

    def has_kernel_law(self) -> bool:
        """Whether the compiled kernel computes this space's torque: its law is one of the four
        the kernel knows (the class that defines ``kernel_arguments``), and no subclass has
        redefined ``torque``."""
        owner = next(c for c in type(self).__mro__ if "kernel_arguments" in vars(c))
        return owner is not ActionSpace and type(self).torque is owner.torque

    def _kernel_arguments(self, law: int, target=None, kp=None, kd=None, kv=None, pos=None,
                          quat=None, posture=None) -> KernelArguments:
        empty2, empty1 = np.zeros((self.n_substeps, 1)), np.zeros(1)
        posture = posture or (np.zeros(self.n_joints), 0.0, 0.0, False, 0)
        return KernelArguments(law, empty2 if target is None else target,
                               empty2 if kp is None else kp, empty2 if kd is None else kd,
                               empty1 if kv is None else kv, empty2 if pos is None else pos,
                               empty2 if quat is None else quat, *posture)

    def __repr__(self) -> str:
        return f"<ActionSpace {self.name}: {self.describe_layout()}>"


# ------------------------------------------------------------------------------------------------
# Joint torque
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointTorqueConfig:
    """Options of ``joint_torque``.

    Attributes:
        fraction: per-joint range of tau_des as a fraction of the actuator limit (dimensionless);
            None (default): the VICES lineage's torque ranges (0.5, 0.5, 0.5, 0.2, 0.2, 0.1, 0.1)
            on a 7-joint arm, (0.5, 0.5, 0.2, 0.2, 0.1, 0.1) on a 6-joint one (by joint role).
    """

    fraction: tuple[float, ...] | None = None


class JointTorque(ActionSpace):
    """``joint_torque``: tau = tau_des + h (paper eq. 2). Field ``torque`` [n], N m."""

    name = "joint_torque"

    def __init__(self, home: RobotState, n_substeps: int = N_SUBSTEPS, interpolate: bool = True,
                 profile: str | ControllerProfile | None = None, backend: str | None = None,
                 **options) -> None:
        super().__init__(home, n_substeps, interpolate, profile, backend)
        self.config = _check_config(JointTorqueConfig, options)
        fraction = self.config.fraction
        if fraction is None:
            fraction = lineage_per_joint(LINEAGE_TORQUE_FRACTION, self.n_joints, "fraction")
        limit = np.asarray(fraction) * home.torque_limit
        self.fields = (Field("torque", -limit, limit, "N m", doc="torque added to gravity/Coriolis"),)

    def reset(self, state: RobotState) -> None:
        self._prev = np.zeros(self.n_joints)
        self._tau = np.zeros((self.n_substeps, self.n_joints))

    def plan(self, action, state: RobotState) -> None:
        tau_des = self.decode(action)["torque"]
        self._tau = self._schedule(self._prev, tau_des)
        self._prev = tau_des

    def torque(self, k: int, state: RobotState) -> np.ndarray:
        return joint.joint_torque(state, self._tau[k])

    def kernel_arguments(self) -> KernelArguments:
        return self._kernel_arguments(0, target=self._tau)


# ------------------------------------------------------------------------------------------------
# Joint velocity
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointVelocityConfig:
    """Options of ``joint_velocity``.

    Attributes:
        max_velocity: |qdot_des| range, rad/s (1.0: within both arms' rated joint speeds).
        time_constant: velocity-loop time constant T, s, for the ``inertia`` gains of the
            ``vicesbook`` profile: ``kv_i = M_ii(q_home) / T`` (N m s/rad), so each joint reaches
            63 % of a velocity step in about T at the home pose, whatever the arm's link
            inertias are. The ``paper`` profile uses the lineage's fixed kv
            (8, 7, 6, 4, 2, 0.5, 0.1) N m s/rad instead.
    """

    max_velocity: float = 1.0
    time_constant: float = 0.05


class JointVelocity(ActionSpace):
    """``joint_velocity``: tau = kv (qdot_des - qdot) + h (paper eq. 3). Field ``velocity`` [n]."""

    name = "joint_velocity"

    def __init__(self, home: RobotState, n_substeps: int = N_SUBSTEPS, interpolate: bool = True,
                 profile: str | ControllerProfile | None = None, backend: str | None = None,
                 **options) -> None:
        super().__init__(home, n_substeps, interpolate, profile, backend)
        self.config = _check_config(JointVelocityConfig, options)
        v = self.config.max_velocity * np.ones(self.n_joints)
        self.fields = (Field("velocity", -v, v, "rad/s", doc="desired joint velocity"),)
        if self.profile.joint_velocity_gains == "lineage":
            try:  # by joint role on a 6-joint arm (vicesbook.control.profile.lineage_per_joint)
                kv = lineage_per_joint(LINEAGE_JOINT_VELOCITY_KV, self.n_joints,
                                       "joint-velocity gains")
            except ValueError as e:
                raise ValueError(f"{e}; use joint_velocity_gains='inertia'") from None
            self.kv = np.array(kv)  # N m s/rad
        else:
            self.kv = np.diag(home.mass_matrix) / self.config.time_constant  # N m s/rad

    def reset(self, state: RobotState) -> None:
        self._prev = np.zeros(self.n_joints)
        self._qdot = np.zeros((self.n_substeps, self.n_joints))

    def plan(self, action, state: RobotState) -> None:
        qdot_des = self.decode(action)["velocity"]
        self._qdot = self._schedule(self._prev, qdot_des)
        self._prev = qdot_des

    def torque(self, k: int, state: RobotState) -> np.ndarray:
        return joint.joint_velocity(state, self._qdot[k], self.kv)

    def kernel_arguments(self) -> KernelArguments:
        return self._kernel_arguments(1, target=self._qdot, kv=self.kv)


# ------------------------------------------------------------------------------------------------
# Joint position / joint impedance (same law, paper eq. 4)
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointImpedanceConfig:
    """Options of ``joint_position`` and ``joint_impedance``.

    Attributes:
        max_delta: |q_des - q| per action, rad (0.2: the VICES lineage's joint delta).
        kp: fixed stiffness of ``joint_position``, 1/s^2 (50: robosuite's joint-position default).
        kp_min, kp_max: per-joint stiffness range of ``joint_impedance``, 1/s^2; None (default):
            the VICES lineage's, (10, 10, 10, 10, 10, 1, 1) to (100, 100, 100, 100, 50, 30, 10)
            on a 7-joint arm, by joint role on a 6-joint one (its joint 3 entries dropped).
        damping_ratio_max: upper end of the damping-ratio range [0, max] (2.0, VICES lineage).
    """

    max_delta: float = 0.2
    kp: float = 50.0
    kp_min: tuple[float, ...] | None = None
    kp_max: tuple[float, ...] | None = None
    damping_ratio_max: float = 2.0


class JointPosition(ActionSpace):
    """``joint_position``: tau = M [kp (q_des - q) - kd qdot] + h, fixed kp, kd = 2 sqrt(kp).

    Field ``delta_q`` [n], rad.
    """

    name = "joint_position"
    variable = False

    def __init__(self, home: RobotState, n_substeps: int = N_SUBSTEPS, interpolate: bool = True,
                 profile: str | ControllerProfile | None = None, backend: str | None = None,
                 **options) -> None:
        super().__init__(home, n_substeps, interpolate, profile, backend)
        self.config = c = _check_config(JointImpedanceConfig, options)
        d = c.max_delta * np.ones(self.n_joints)
        fields = [Field("delta_q", -d, d, "rad", doc="q_des - q")]
        if self.variable:
            fields += [
                Field("stiffness",
                      lineage_per_joint(LINEAGE_JOINT_KP_MIN, self.n_joints, "kp_min")
                      if c.kp_min is None else c.kp_min,
                      lineage_per_joint(LINEAGE_JOINT_KP_MAX, self.n_joints, "kp_max")
                      if c.kp_max is None else c.kp_max,
                      "1/s^2", self.profile.stiffness_scale, "kp per joint"),
                Field("damping_ratio", np.zeros(self.n_joints),
                      c.damping_ratio_max * np.ones(self.n_joints), "1", doc="kd = 2 zeta sqrt(kp)"),
            ]
        self.fields = tuple(fields)
        self._kp_fixed = c.kp * np.ones(self.n_joints)

    def _gains(self, values: dict) -> tuple[np.ndarray, np.ndarray]:
        return self._kp_fixed, np.ones(self.n_joints)

    def reset(self, state: RobotState) -> None:
        kp, zeta = self._gains(self.decode(self.zero_action()))
        self._prev = (state.q.copy(), kp, zeta)
        n = self.n_substeps
        self._q, self._kp = np.tile(state.q, (n, 1)), np.tile(kp, (n, 1))
        self._kd = 2.0 * np.tile(zeta, (n, 1)) * np.sqrt(self._kp)

    def plan(self, action, state: RobotState) -> None:
        values = self.decode(action)
        self.set_goal(state.q + values["delta_q"], *self._gains(values))

    def set_goal(self, q_goal: np.ndarray, kp: np.ndarray, zeta: np.ndarray) -> None:
        """Interpolate from the previous goal and gains to these (absolute joint positions)."""
        q0, kp0, zeta0 = self._prev
        if self.backend == "numpy":
            self._q = self._schedule(q0, q_goal)
            self._kp = self._schedule(kp0, kp)
            self._kd = 2.0 * self._schedule(zeta0, zeta) * np.sqrt(self._kp)
        else:  # the same rows, compiled (one call instead of ~20 small numpy ones)
            shape, n = (self.n_substeps, self.n_joints), self.n_joints
            self._q, self._kp, self._kd = np.empty(shape), np.empty(shape), np.empty(shape)
            kernels.linear_rows(_row(q0, n), _row(q_goal, n), self.interpolate, self._q)
            kernels.gain_rows(_row(kp0, n), _row(kp, n), _row(zeta0, n), _row(zeta, n),
                               self.interpolate, self._kp, self._kd)
        self._prev = (np.asarray(q_goal, float).copy(), kp, zeta)

    def torque(self, k: int, state: RobotState) -> np.ndarray:
        return joint.joint_impedance(state, self._q[k], self._kp[k], self._kd[k])

    def kernel_arguments(self) -> KernelArguments:
        return self._kernel_arguments(2, target=self._q, kp=self._kp, kd=self._kd)


class JointImpedance(JointPosition):
    """``joint_impedance``: the joint-position law with kp and damping ratio from the policy.

    Fields ``delta_q`` [n] rad, ``stiffness`` [n] 1/s^2 (the profile's scale: linear for
    ``paper``, a = 0 giving (kp_min + kp_max) / 2 = 55 1/s^2 on joint 1; log for ``vicesbook``,
    giving sqrt(kp_min kp_max) = 31.6), ``damping_ratio`` [n].
    """

    name = "joint_impedance"
    variable = True

    def _gains(self, values: dict) -> tuple[np.ndarray, np.ndarray]:
        return values["stiffness"], values["damping_ratio"]


# ------------------------------------------------------------------------------------------------
# End-effector impedance: fixed presets and VICES
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EEImpedanceConfig:
    """Options of the end-effector spaces (``ee_low``, ``ee_medium``, ``ee_high``, ``vices``).

    Attributes:
        max_delta_pos: |dp| per axis per action, m (0.05, VICES lineage).
        max_delta_ori: |dr| per axis per action, rad (0.2, VICES lineage).
        kp: fixed stiffness for the presets, 1/s^2 (None: the preset's value).
        kp_min, kp_max: VICES stiffness range, 1/s^2 (10, 300: VICES lineage).
        damping_ratio_max: VICES damping-ratio range [0, max] (2.0, VICES lineage).
        posture: add the null-space posture term pulling towards the home pose (True).
        posture_kp: its stiffness, 1/s^2 (10, VICES lineage nullspace gain).
    """

    max_delta_pos: float = 0.05
    max_delta_ori: float = 0.2
    kp: float | None = None
    kp_min: float = 10.0
    kp_max: float = 300.0
    damping_ratio_max: float = 2.0
    posture: bool = True
    posture_kp: float = 10.0


class EEImpedance(ActionSpace):
    """End-effector impedance with fixed gains (paper eq. 5). Fields ``delta_pos`` [3] m and
    ``delta_ori`` [3] rad (world-frame rotation vector)."""

    name = "ee_medium"
    preset_kp: ClassVar[float] = 150.0
    variable: ClassVar[bool] = False

    def __init__(self, home: RobotState, n_substeps: int = N_SUBSTEPS, interpolate: bool = True,
                 profile: str | ControllerProfile | None = None, backend: str | None = None,
                 **options) -> None:
        super().__init__(home, n_substeps, interpolate, profile, backend)
        self.config = c = _check_config(EEImpedanceConfig, options)
        dp, dr = c.max_delta_pos * np.ones(3), c.max_delta_ori * np.ones(3)
        fields = [Field("delta_pos", -dp, dp, "m", doc="p_goal - p, world frame"),
                  Field("delta_ori", -dr, dr, "rad", doc="R_goal (-) R, world-frame rotation vector")]
        if self.variable:
            fields += [
                Field("stiffness", c.kp_min * np.ones(6), c.kp_max * np.ones(6), "1/s^2",
                      self.profile.stiffness_scale, "kp per axis: x y z rx ry rz"),
                Field("damping_ratio", np.zeros(6), c.damping_ratio_max * np.ones(6), "1",
                      doc="kd = 2 zeta sqrt(kp) per axis"),
            ]
        self.fields = tuple(fields)
        kp = self.preset_kp if c.kp is None else c.kp
        self._kp_fixed = kp * np.ones(6)
        self.posture = operational.Posture(home.q.copy(), c.posture_kp) if c.posture else None
        # the compiled kernel's flat arguments
        self._posture_q0 = home.q.copy() if self.posture is None else self.posture.q0
        self._posture_kp = 0.0 if self.posture is None else float(self.posture.kp)
        self._posture_kd = 0.0 if self.posture is None else float(self.posture.kd)
        self._form_code = kernels.FORM_CODES[self.profile.lambda_form]
        self._no_jdot = np.zeros(6)
        if self.profile.jdot and self.backend == "compiled" and home.jdot_qdot is None:
            raise ValueError("the profile's jdot needs states read with Jdot qdot")

    def _gains(self, values: dict) -> tuple[np.ndarray, np.ndarray]:
        return self._kp_fixed, np.ones(6)

    def reset(self, state: RobotState) -> None:
        kp, zeta = self._gains(self.decode(self.zero_action()))
        n = self.n_substeps
        self._prev = (state.ee_pos_world.copy(), state.ee_quat_world.copy(), kp, zeta)
        self._pos = np.tile(state.ee_pos_world, (n, 1))
        self._quat = np.tile(state.ee_quat_world, (n, 1))
        self._kp = np.tile(kp, (n, 1))
        self._kd = 2.0 * np.tile(zeta, (n, 1)) * np.sqrt(self._kp)

    def plan(self, action, state: RobotState) -> None:
        values = self.decode(action)
        pos_goal = state.ee_pos_world + values["delta_pos"]
        if self.backend == "numpy":
            quat_goal = rotate_quat(values["delta_ori"], state.ee_quat_world)
        else:
            quat_goal = np.empty(4)
            kernels.rotate_quat(values["delta_ori"], state.ee_quat_world, quat_goal)
        self.set_goal(pos_goal, quat_goal, *self._gains(values))

    def set_goal(self, pos_goal: np.ndarray, quat_goal: np.ndarray, kp: np.ndarray,
                 zeta: np.ndarray) -> None:
        """Interpolate from the previous goal and gains to these (absolute, world frame)."""
        p0, q0, kp0, zeta0 = self._prev
        n = self.n_substeps
        if self.backend == "numpy":
            self._pos = self._schedule(p0, pos_goal)
            self._quat = (slerp_schedule(q0, quat_goal, n) if self.interpolate
                          else np.tile(quat_goal, (n, 1)))
            self._kp = self._schedule(kp0, kp)
            self._kd = 2.0 * self._schedule(zeta0, zeta) * np.sqrt(self._kp)
        else:  # the same rows, compiled (one call instead of ~40 small numpy ones)
            self._pos, self._quat = np.empty((n, 3)), np.empty((n, 4))
            self._kp, self._kd = np.empty((n, 6)), np.empty((n, 6))
            kernels.linear_rows(_row(p0, 3), _row(pos_goal, 3), self.interpolate, self._pos)
            kernels.slerp_rows(_row(q0, 4), _row(quat_goal, 4), self.interpolate, self._quat)
            kernels.gain_rows(_row(kp0, 6), _row(kp, 6), _row(zeta0, 6), _row(zeta, 6),
                               self.interpolate, self._kp, self._kd)
        self._prev = (np.asarray(pos_goal, float).copy(), self._quat[-1].copy(), kp, zeta)

    def torque(self, k: int, state: RobotState) -> np.ndarray:
        if self.backend == "numpy":  # the readable reference law
            return operational.ee_impedance(state, self._pos[k], self._quat[k], self._kp[k],
                                            self._kd[k], self.posture, self.profile.lambda_form,
                                            self.profile.jdot)
        out = np.empty(self.n_joints)
        kernels.ee_impedance_torque(
            state.jac_world, state.lambda_inv, state.mass_matrix, state.bias, state.q, state.qdot,
            state.ee_twist_world, state.ee_pos_world, state.ee_quat_world, self._pos[k],
            self._quat[k], self._kp[k], self._kd[k], self._posture_q0, self._posture_kp,
            self._posture_kd, self.posture is not None, self._form_code,
            self._no_jdot if state.jdot_qdot is None else state.jdot_qdot, self.profile.jdot,
            state.torque_limit, out)
        return out

    def kernel_arguments(self) -> KernelArguments:
        return self._kernel_arguments(
            3, kp=self._kp, kd=self._kd, pos=self._pos, quat=self._quat,
            posture=(self._posture_q0, self._posture_kp, self._posture_kd,
                     self.posture is not None, self._form_code))


class EELow(EEImpedance):
    name = "ee_low"
    preset_kp = 10.0


class EEMedium(EEImpedance):
    name = "ee_medium"
    preset_kp = 150.0


class EEHigh(EEImpedance):
    name = "ee_high"
    preset_kp = 300.0


class Vices(EEImpedance):
    """``vices``: end-effector impedance with per-axis stiffness and damping from the policy.

    Fields ``delta_pos`` [3] m, ``delta_ori`` [3] rad, ``stiffness`` [6] 1/s^2 over [10, 300] in
    the profile's scale (``paper``: linear, a = 0 gives 155, the lineage's; ``vicesbook``: log,
    a = 0 gives sqrt(10 * 300) = 54.8), ``damping_ratio`` [6] (linear over [0, 2]; a = 0 gives 1,
    critical damping).
    """

    name = "vices"
    variable = True

    def _gains(self, values: dict) -> tuple[np.ndarray, np.ndarray]:
        return values["stiffness"], values["damping_ratio"]


ACTION_SPACES: dict[str, type[ActionSpace]] = {
    cls.name: cls
    for cls in (JointTorque, JointVelocity, JointPosition, JointImpedance,
                EELow, EEMedium, EEHigh, Vices)
}
EE_SPACES = ("ee_low", "ee_medium", "ee_high", "vices")
JOINT_SPACES = ("joint_torque", "joint_velocity", "joint_position", "joint_impedance")


def make_action_space(name: str, home: RobotState, n_substeps: int = N_SUBSTEPS,
                      **options) -> ActionSpace:
    """Build an action space by name for an arm whose home-pose state is ``home``.

    ``options``: the fields of the space's config dataclass, plus ``interpolate`` (default True:
    linear interpolation of targets and gains over the substeps; False: zero-order hold),
    ``profile`` (a :class:`~vicesbook.control.profile.ControllerProfile` or its name; default
    ``paper``) and ``backend`` (``compiled``, the default when numba is installed, runs the
    end-effector law as one numba kernel; ``numpy`` runs the reference functions of
    :mod:`vicesbook.control.operational`; the joint-space laws are numpy in both).
    """
    try:
        cls = ACTION_SPACES[name]
    except KeyError:
        raise ValueError(f"unknown action space {name!r}; choose one of "
                         f"{', '.join(ACTION_SPACES)}") from None
    return cls(home, n_substeps, **options)
