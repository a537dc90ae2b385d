"""The robot-state snapshot that every controller reads, once per physics substep.

Frames: everything is expressed in the MuJoCo world frame (suffix ``_world``); the Jacobian is
stacked ``[linear; angular]`` so that ``jac_world @ qdot = [v; w]`` (m/s; rad/s). Quaternions are
``(w, x, y, z)``.

Read after ``mj_step1`` (positions and velocities computed for the current state) and before
``mj_step2``: then kinematics, ``M``'s factor and the bias forces are fresh for this substep.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True, slots=True)
class RobotState:
    """One immutable snapshot of an n-DoF arm (n = 7 here).

    Attributes:
        q: joint positions, rad, (n,).
        qdot: joint velocities, rad/s, (n,).
        mass_matrix: joint-space inertia M(q), kg m^2, (n, n); includes armature.
        bias: gravity + Coriolis/centrifugal torques h(q, qdot) (MuJoCo ``qfrc_bias``), N m, (n,).
        ee_pos_world: end-effector site position, m, (3,).
        ee_quat_world: end-effector site orientation, (4,) w x y z.
        jac_world: end-effector Jacobian [J_pos; J_ori], (6, n).
        ee_twist_world: end-effector twist [v; w] = J qdot, (6,).
        lambda_inv: J M^-1 J^T, the inverse operational-space inertia, (6, 6).
        torque_limit: symmetric actuator limits, N m, (n,) (constant; shared, not copied).
        jdot_qdot: ``Jdot qdot``, the end-effector acceleration at zero joint acceleration,
            [m/s^2; rad/s^2], (6,); only when the reader was built with ``with_jdot=True``
            (``mj_jacDot``), else None.
    """

    q: np.ndarray
    qdot: np.ndarray
    mass_matrix: np.ndarray
    bias: np.ndarray
    ee_pos_world: np.ndarray
    ee_quat_world: np.ndarray
    jac_world: np.ndarray
    ee_twist_world: np.ndarray
    lambda_inv: np.ndarray
    torque_limit: np.ndarray
    jdot_qdot: np.ndarray | None = None

    def operational_inertia(self) -> np.ndarray:
        """Lambda = (J M^-1 J^T)^-1, the end-effector inertia, (6, 6). Not for the 500 Hz loop."""
        return np.linalg.inv(self.lambda_inv)


class StateReader:
    """Reads :class:`RobotState` snapshots of one arm from raw ``MjModel`` / ``MjData``.

    Args:
        model: the compiled model.
        dof_start: index of the arm's first degree of freedom; the arm's n dofs must be contiguous
            (true for any arm attached as one kinematic chain).
        qpos_start: index of the arm's first qpos entry.
        n: number of arm joints.
        site_id: the end-effector site.
        torque_limit: (n,) actuator limits, N m.
        with_jdot: also compute ``Jdot qdot`` (one ``mj_jacDot`` call per read).

    Other bodies in the model (a door leaf, free objects) are not kinematically connected to the
    arm, so M is block diagonal and the arm's block and Jacobian columns are exact.
    """

    def __init__(self, model: mujoco.MjModel, dof_start: int, qpos_start: int, n: int,
                 site_id: int, torque_limit: np.ndarray, with_jdot: bool = False) -> None:
        self._model = model
        self._dofs = slice(dof_start, dof_start + n)
        self._qpos = slice(qpos_start, qpos_start + n)
        self._site = site_id
        nv = model.nv
        self._jac = np.zeros((6, nv))
        self._jac_pos = self._jac[:3]
        self._jac_ori = self._jac[3:]
        self._minv_jt = np.zeros((6, nv))
        self._mass = np.zeros((nv, nv))
        self._torque_limit = np.asarray(torque_limit, dtype=float)
        self._torque_limit.setflags(write=False)
        self._with_jdot = with_jdot
        self._jdot = np.zeros((6, nv))
        self._site_body = int(model.site_bodyid[site_id])

    @classmethod
    def for_arm(cls, physics, arm, torque_limit: np.ndarray | None = None,
                with_jdot: bool = False) -> "StateReader":
        """Build a reader from a dm_control ``Physics`` and a :class:`vicesbook.robots.Arm`
        (``torque_limit``: default the arm's motor limits)."""
        joints = physics.bind(arm.joints)
        dofs = np.asarray(joints.dofadr)
        qpos = np.asarray(joints.qposadr)
        n = len(dofs)
        if not (np.all(np.diff(dofs) == 1) and np.all(np.diff(qpos) == 1)):
            raise ValueError("the arm's degrees of freedom must be contiguous")
        site_id = physics.model.name2id(arm.ee_site.full_identifier, "site")
        limit = arm.torque_limits if torque_limit is None else torque_limit
        return cls(physics.model.ptr, int(dofs[0]), int(qpos[0]), n, site_id, limit, with_jdot)

    @property
    def dofs(self) -> slice:
        """The arm's degrees of freedom (``qvel``, ``qfrc_bias`` entries)."""
        return self._dofs

    @property
    def qpos(self) -> slice:
        """The arm's ``qpos`` entries."""
        return self._qpos

    @property
    def site_id(self) -> int:
        """The end-effector site."""
        return self._site

    @property
    def site_body(self) -> int:
        """The body that carries the end-effector site."""
        return self._site_body

    @property
    def torque_limit(self) -> np.ndarray:
        """(n,) the torque limits the laws saturate at, N m (read-only)."""
        return self._torque_limit

    def read_kinematics(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Only ``(ee_pos_world, ee_quat_world, jac_world)``: enough after ``mj_kinematics`` +
        ``mj_comPos`` (inverse kinematics), without the inertia that ``read`` needs."""
        mujoco.mj_jacSite(self._model, data, self._jac_pos, self._jac_ori, self._site)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[self._site])
        return data.site_xpos[self._site].copy(), quat, self._jac[:, self._dofs].copy()

    def read(self, data: mujoco.MjData) -> RobotState:
        m, s = self._model, self._dofs
        mujoco.mj_jacSite(m, data, self._jac_pos, self._jac_ori, self._site)
        mujoco.mj_solveM(m, data, self._minv_jt, self._jac)  # rows: M^-1 J^T
        mujoco.mj_fullM(m, data, self._mass)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[self._site])
        jdot_qdot = None
        if self._with_jdot:
            mujoco.mj_jacDot(m, data, self._jdot[:3], self._jdot[3:], data.site_xpos[self._site],
                             self._site_body)
            jdot_qdot = self._jdot @ data.qvel
        return RobotState(
            q=data.qpos[self._qpos].copy(),
            qdot=data.qvel[s].copy(),
            mass_matrix=self._mass[s, s].copy(),
            bias=data.qfrc_bias[s].copy(),
            ee_pos_world=data.site_xpos[self._site].copy(),
            ee_quat_world=quat,
            jac_world=self._jac[:, s].copy(),
            ee_twist_world=self._jac @ data.qvel,
            lambda_inv=self._jac @ self._minv_jt.T,
            torque_limit=self._torque_limit,
            jdot_qdot=jdot_qdot,
        )
