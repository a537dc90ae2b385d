"""End-effector (operational-space) impedance control (paper eq. 5 and VICES).

The law, with a = [a_pos; a_ori] the desired end-effector acceleration::

    a_pos = kp_pos (p_des - p) - kd_pos v
    a_ori = kp_ori (R_des (-) R) - kd_ori w
    tau   = J^T Lambda (a - J a_0) + M a_0 + h(q, qdot),     Lambda = (J M^-1 J^T)^-1

``R_des (-) R`` is the rotation vector of ``R_des R^T`` (world frame), ``h`` the gravity and
Coriolis torques. ``J^T Lambda a`` splits as ``J_pos^T (Lambda a)_pos + J_ori^T (Lambda a)_ori``:
the paper's ``J_pos^T Lambda_pos [...] + J_ori^T Lambda_ori [...]`` with ``Lambda_pos`` and
``Lambda_ori`` the position and orientation rows of the full 6x6 Lambda, which dynamically
decouples the six axes (a straight end-effector path for a position step).

Where it comes from: the torque is ``M qddot + h`` for the joint acceleration that solves the
inertia-weighted least-squares problem

    min_qddot  1/2 (qddot - a_0)^T M (qddot - a_0)   s.t.   J qddot = a

whose solution is ``qddot = a_0 + M^-1 J^T Lambda (a - J a_0)``. With ``a_0 = 0`` this is the
classic ``tau = J^T Lambda a + h``. ``a_0 = kp_null (q_0 - q) - kd_null qdot`` is the optional
null-space posture term: it pulls the redundant (7th) degree of freedom towards the posture
``q_0`` without any effect on the end-effector acceleration (``J M^-1 (M a_0 - J^T Lambda J a_0)
= 0``): the dynamically consistent null-space projection of Khatib (1987).

Variants (``lambda_form``, ``jdot``; chosen by a :class:`~vicesbook.control.profile.ControllerProfile`):

* ``full``: the law above, the full 6x6 Lambda (straight end-effector paths);
* ``decoupled``: ``tau = J_pos^T Lambda_pos a_pos + J_ori^T Lambda_ori a_ori (+ null-space term)``
  with ``Lambda_pos = (J_pos M^-1 J_pos^T)^-1`` and ``Lambda_ori = (J_ori M^-1 J_ori^T)^-1``
  inverted separately: the authors' code and robosuite 1.5.2. The null-space projection keeps
  the full Lambda, as that code does (``N = I - Jbar J``, ``Jbar = M^-1 J^T Lambda``);
* ``blocks``: ``Lambda_pos`` and ``Lambda_ori`` are the diagonal blocks of the full Lambda (the
  letter of the paper's eq. 5).

Only ``full`` gives ``J qddot = a`` exactly; the other two leave a position-orientation coupling
(see notebook 01). ``jdot=True`` replaces ``a`` with ``a - Jdot qdot`` (the velocity-product term
of ``xddot = J qddot + Jdot qdot``), which the paper's lineage neglects.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from vicesbook.control.joint import saturate
from vicesbook.control.profile import LAMBDA_FORMS
from vicesbook.control.state import RobotState

CHOLESKY_MINDIAG = 1e-10  # floor for Lambda^-1's Cholesky pivots (keeps singular poses finite)


@dataclass(frozen=True)
class Posture:
    """Null-space posture target: ``a_0 = kp (q_0 - q) - kd qdot`` (1/s^2, 1/s).

    Defaults: kp = 10 (robosuite vices_iros19 nullspace gain), critically damped kd = 2 sqrt(kp).
    """

    q0: np.ndarray
    kp: float = 10.0

    @property
    def kd(self) -> float:
        return 2.0 * np.sqrt(self.kp)


def orientation_error(quat_goal: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """``R_goal (-) R``: the world-frame rotation vector e with ``exp([e]x) R = R_goal``, rad.

    ``mju_subQuat`` returns the difference in the local frame of ``quat``; rotating it by ``quat``
    expresses it in the world frame, where the rotational Jacobian lives (used unrotated, the
    end effector settles with a ~2 cm steady-state error).
    """
    local = np.empty(3)
    mujoco.mju_subQuat(local, quat_goal, quat)
    world = np.empty(3)
    mujoco.mju_rotVecQuat(world, local, quat)
    return world


def _chol_solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    chol = matrix.copy()
    mujoco.mju_cholFactor(chol, CHOLESKY_MINDIAG)
    out = np.empty(rhs.size)
    mujoco.mju_cholSolve(out, chol, rhs)
    return out


def lambda_solve(lambda_inv: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``Lambda rhs = (J M^-1 J^T)^-1 rhs`` by Cholesky (1.4 us against 10 us for np.linalg)."""
    return _chol_solve(lambda_inv, rhs)


def lambda_apply(lambda_inv: np.ndarray, a: np.ndarray, form: str = "full") -> np.ndarray:
    """The operational force ``Lambda a`` (6,) for one of the three Lambda forms.

    ``full``: ``(J M^-1 J^T)^-1 a``. ``decoupled``: ``[(Li_pp)^-1 a_pos; (Li_oo)^-1 a_ori]`` with
    ``Li = J M^-1 J^T`` (separate inversions of its diagonal blocks). ``blocks``: the diagonal
    blocks of the full inverse applied to ``a_pos`` and ``a_ori``.
    """
    if form == "full":
        return _chol_solve(lambda_inv, a)
    if form == "decoupled":
        out = np.empty(6)
        out[:3] = _chol_solve(lambda_inv[:3, :3], a[:3])
        out[3:] = _chol_solve(lambda_inv[3:, 3:], a[3:])
        return out
    if form == "blocks":
        lam = operational_inertia(lambda_inv)
        out = np.empty(6)
        out[:3] = lam[:3, :3] @ a[:3]
        out[3:] = lam[3:, 3:] @ a[3:]
        return out
    raise ValueError(f"unknown lambda_form {form!r}; choose one of {', '.join(LAMBDA_FORMS)}")


def operational_inertia(lambda_inv: np.ndarray) -> np.ndarray:
    """The full ``Lambda = (J M^-1 J^T)^-1``, (6, 6), by Cholesky."""
    chol = lambda_inv.copy()
    mujoco.mju_cholFactor(chol, CHOLESKY_MINDIAG)
    lam = np.empty((6, 6))
    column = np.empty(6)
    for i, e in enumerate(np.eye(6)):
        mujoco.mju_cholSolve(column, chol, e)
        lam[:, i] = column
    return lam


def ee_acceleration(state: RobotState, pos_goal: np.ndarray, quat_goal: np.ndarray,
                    kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
    """The impedance law's desired end-effector acceleration ``a = kp e - kd [v; w]``, (6,).

    Args:
        pos_goal: desired position, m (world). quat_goal: desired orientation (w x y z, world).
        kp: stiffness per axis [x y z rx ry rz], 1/s^2. kd: damping per axis, 1/s.
    """
    error = np.empty(6)
    np.subtract(pos_goal, state.ee_pos_world, out=error[:3])
    local = np.empty(3)
    mujoco.mju_subQuat(local, quat_goal, state.ee_quat_world)  # see orientation_error
    mujoco.mju_rotVecQuat(error[3:], local, state.ee_quat_world)
    return kp * error - kd * state.ee_twist_world


def ee_torque(state: RobotState, a: np.ndarray, posture: Posture | None = None,
              lambda_form: str = "full", jdot: bool = False) -> np.ndarray:
    """Joint torques for a desired end-effector acceleration ``a``, before bias and saturation.

    ``J^T Lambda (a [- Jdot qdot]) [+ M a_0 - J^T Lambda_full J a_0]`` with Lambda in the chosen
    form (see the module docstring).
    """
    jac = state.jac_world
    if jdot:
        if state.jdot_qdot is None:
            raise ValueError("jdot=True needs a state read with Jdot qdot "
                             "(StateReader(..., with_jdot=True))")
        a = a - state.jdot_qdot
    if posture is None:
        return jac.T @ lambda_apply(state.lambda_inv, a, lambda_form)
    a0 = posture.kp * (posture.q0 - state.q) - posture.kd * state.qdot
    if lambda_form == "full":
        return jac.T @ lambda_solve(state.lambda_inv, a - jac @ a0) + state.mass_matrix @ a0
    null = state.mass_matrix @ a0 - jac.T @ lambda_solve(state.lambda_inv, jac @ a0)
    return jac.T @ lambda_apply(state.lambda_inv, a, lambda_form) + null


def ee_impedance(state: RobotState, pos_goal: np.ndarray, quat_goal: np.ndarray,
                 kp: np.ndarray, kd: np.ndarray, posture: Posture | None = None,
                 lambda_form: str = "full", jdot: bool = False) -> np.ndarray:
    """End-effector impedance torques ``tau = J^T Lambda (a - J a_0) + M a_0 + h``, saturated.

    See the module docstring for the law, its derivation and the ``lambda_form`` / ``jdot``
    variants. ``kd = 2 sqrt(kp)`` is critical damping on each axis, because Lambda turns the end
    effector into a unit-mass system (exactly so for ``full``).
    """
    a = ee_acceleration(state, pos_goal, quat_goal, kp, kd)
    return saturate(ee_torque(state, a, posture, lambda_form, jdot) + state.bias, state)


def jacobian_transpose_impedance(state: RobotState, pos_goal: np.ndarray, quat_goal: np.ndarray,
                                 kp: np.ndarray, kd: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """The law *without* Lambda, for comparison: ``tau = J^T (m * a) + h``, saturated.

    ``mass`` (6,) is a constant diagonal stand-in for Lambda (kg, kg m^2). Because the true
    operational-space inertia is neither diagonal nor constant, the axes stay coupled: a
    straight-line step then follows a curved path (see notebook 01).
    """
    a = ee_acceleration(state, pos_goal, quat_goal, kp, kd)
    return saturate(state.jac_world.T @ (mass * a) + state.bias, state)
