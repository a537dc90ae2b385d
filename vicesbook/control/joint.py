"""Joint-space control laws (paper eqs. 2-4): small pure functions ``(state, targets, gains) -> tau``.

Every law adds the bias torques h(q, qdot) (gravity + Coriolis/centrifugal, MuJoCo ``qfrc_bias``)
and saturates the result at the actuator limits: ``tau = clip(tau_law + h, -tau_max, tau_max)``.
Saturation is the only clipping done here; it is what the real motor would do.
"""

from __future__ import annotations

import numpy as np

from vicesbook.control.state import RobotState


def saturate(tau: np.ndarray, state: RobotState) -> np.ndarray:
    """Clip torques to the actuator limits: ``clip(tau, -tau_max, tau_max)``.

    (``minimum(maximum(...))``: the same result as ``np.clip`` at half its cost on 7 entries.)
    """
    limit = state.torque_limit
    return np.minimum(np.maximum(tau, -limit), limit)


def joint_torque(state: RobotState, tau_des: np.ndarray) -> np.ndarray:
    """Joint torques (paper eq. 2): ``tau = tau_des + h(q, qdot)``.

    The policy's torque rides on top of gravity/Coriolis compensation, so ``tau_des = 0`` holds.
    """
    return saturate(tau_des + state.bias, state)


def joint_velocity(state: RobotState, qdot_des: np.ndarray, kv: np.ndarray) -> np.ndarray:
    """Joint velocities (paper eq. 3): ``tau = kv (qdot_des - qdot) + h(q, qdot)``.

    Args:
        qdot_des: desired joint velocities, rad/s.
        kv: velocity gains, N m s / rad.
    """
    return saturate(kv * (qdot_des - state.qdot) + state.bias, state)


def joint_impedance(state: RobotState, q_des: np.ndarray, kp: np.ndarray,
                    kd: np.ndarray) -> np.ndarray:
    """Joint positions / joint impedance (paper eq. 4): ``tau = M [kp (q_des - q) - kd qdot] + h``.

    Scaling by the inertia M makes every joint a unit-inertia mass-spring-damper,
    ``qddot = kp (q_des - q) - kd qdot``, so ``kd = 2 sqrt(kp)`` is critical damping on every joint.

    Args:
        q_des: desired joint positions, rad.
        kp: stiffness per joint, 1/s^2 (the torque is M times this acceleration).
        kd: damping per joint, 1/s.
    """
    qddot = kp * (q_des - state.q) - kd * state.qdot
    return saturate(state.mass_matrix @ qddot + state.bias, state)
