"""Inverse kinematics for episode initialisation (not a controller): damped least squares.

    dq = J^T (J J^T + mu^2 I)^-1 [p* - p; R* (-) R],    q <- q + dq,   repeated to convergence

used to place the end effector at a randomised start pose before an episode begins.
"""

from __future__ import annotations

import mujoco
import numpy as np

from vicesbook.control.operational import orientation_error


def solve_ik(controller, pos_goal: np.ndarray, quat_goal: np.ndarray, damping: float = 1e-2,
             tol: float = 1e-5, max_iters: int = 100, fixed: tuple[int, ...] = ()) -> float:
    """Move the arm's joints (at rest) so that the end effector reaches the pose; returns the
    remaining pose error norm (m and rad mixed). Joint positions stay inside their ranges; the
    joints of index ``fixed`` (0-based) keep their positions (their Jacobian columns are zeroed,
    so a 7-joint arm with one fixed still reaches a 6-DOF pose away from singularities)."""
    physics = controller.physics
    joints = physics.bind(controller.arm.joints)
    lo, hi = joints.range[:, 0], joints.range[:, 1]
    m, d = physics.model.ptr, physics.data.ptr
    err_norm = np.inf
    for _ in range(max_iters):
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        s = controller.reader.read_kinematics(d)
        err = np.concatenate((pos_goal - s[0], orientation_error(quat_goal, s[1])))
        err_norm = float(np.linalg.norm(err))
        if err_norm < tol:
            break
        jac = s[2]
        if fixed:
            jac = jac.copy()
            jac[:, list(fixed)] = 0.0
        dq = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(6), err)
        joints.qpos = np.clip(joints.qpos + dq, lo, hi)
    joints.qvel = 0.0
    mujoco.mj_forward(m, d)
    return err_norm
