"""The notebooks' studies: small closed-loop experiments that each return a tidy table.

* The control laws on an arm in free space (notebook 01): :func:`step_response` and its
  :func:`step_metrics`, :func:`lambda_form_comparison`, :func:`gain_grid`, :func:`torque_trace`.
  Each runs the real 500 Hz loop of :mod:`vicesbook.control.loop`.
* How hard pressing pays on the wiping task (notebook 05): :func:`pressing_study`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from vicesbook.control import free_space_controller
from vicesbook.control.operational import jacobian_transpose_impedance, orientation_error
from vicesbook.control.profile import LAMBDA_FORMS, PAPER
from vicesbook.robots.arm import PHYSICS_TIMESTEP
from vicesbook.tasks import make
from vicesbook.tasks.wiping import force_penalties, scripted_policy

SETTLE_TOLERANCE = 0.02  # settling: within 2 % of the step size for good


def step_response(robot: str = "panda", distance: float = 0.1, axis: int | np.ndarray = 0,
                  kp: float = 150.0, zeta: float = 1.0, duration: float = 2.0,
                  law: str = "operational", lambda_form: str = "full",
                  jdot: bool = False) -> pd.DataFrame:
    """A ``distance`` (m) end-effector step along ``axis`` (index or unit vector), held for
    ``duration`` s, with stiffness ``kp`` (1/s^2) and damping ratio ``zeta`` on every axis.

    ``law``: ``operational`` (the Lambda-scaled law of ``ee_medium`` / ``vices``) or
    ``jacobian_transpose`` (no Lambda: one constant mass per translation / rotation, the mean of
    Lambda's diagonal at the start). ``lambda_form`` (``full``, ``decoupled``, ``blocks``) and
    ``jdot`` complete the operational law (see :mod:`vicesbook.control.profile`); the other
    profile choices do not act on this experiment.
    Returns one row per physics step: time, position relative to the start, distance along the
    step direction and off the straight line, all in m, and the tool's rotation away from its
    start orientation, degrees.
    """
    if law not in ("operational", "jacobian_transpose"):
        raise ValueError(f"unknown law {law!r}; choose one of operational, jacobian_transpose")
    direction = np.eye(3)[axis] if np.ndim(axis) == 0 else np.asarray(axis, float)
    direction = direction / np.linalg.norm(direction)
    profile = PAPER.replace(lambda_form=lambda_form, jdot=jdot)
    c = free_space_controller(robot, "ee_medium", profile=profile)
    s0 = c.read_state()
    p0, q0 = s0.ee_pos_world.copy(), s0.ee_quat_world.copy()
    goal = p0 + distance * direction
    kp_v, zeta_v = np.full(6, kp), np.full(6, zeta)
    kd_v = 2 * zeta_v * np.sqrt(kp_v)
    lam = np.diag(s0.operational_inertia())
    mass = np.concatenate((np.full(3, lam[:3].mean()), np.full(3, lam[3:].mean())))
    rows = []
    for k in range(int(round(duration / PHYSICS_TIMESTEP))):
        if law == "operational":
            state = c.substep(k % c.n_substeps,
                              lambda s: c.space.set_goal(goal, q0, kp_v, zeta_v))
        else:  # same loop, another torque law
            import mujoco

            m, d = c.physics.model.ptr, c.physics.data.ptr
            mujoco.mj_step1(m, d)
            state = c.reader.read(d)
            d.ctrl[c.ctrl_slice] = jacobian_transpose_impedance(state, goal, q0, kp_v, kd_v, mass)
            mujoco.mj_step2(m, d)
        rel = state.ee_pos_world - p0
        along = float(rel @ direction)
        rows.append({"t": k * PHYSICS_TIMESTEP, "x": rel[0], "y": rel[1], "z": rel[2],
                     "along": along, "off_line": float(np.linalg.norm(rel - along * direction)),
                     "error": float(np.linalg.norm(state.ee_pos_world - goal)),
                     "rotation_deg": float(np.rad2deg(np.linalg.norm(
                         orientation_error(state.ee_quat_world, q0))))})
    return pd.DataFrame(rows)


def step_metrics(response: pd.DataFrame, distance: float = 0.1) -> dict:
    """Overshoot (% of the step), 2 % settling time (s), final error and path deviation (m)."""
    outside = response.index[response["error"] > SETTLE_TOLERANCE * distance]
    settle = response["t"].iloc[outside[-1] + 1] if len(outside) and outside[-1] + 1 < len(
        response) else (0.0 if not len(outside) else np.nan)
    return {"overshoot_pct": max(0.0, 100 * (response["along"].max() - distance) / distance),
            "settling_time_s": float(settle), "final_error_m": float(response["error"].iloc[-1]),
            "max_off_line_m": float(response["off_line"].max()),
            "max_rotation_deg": float(response["rotation_deg"].max())}


def lambda_form_comparison(robots=("panda", "sawyer"), forms=LAMBDA_FORMS, distance: float = 0.1,
                           kp: float = 150.0, duration: float = 2.0) -> pd.DataFrame:
    """The three Lambda forms on the same end-effector steps (x, y, z, and the diagonal), on
    each robot: one row per robot x form x direction with the step metrics (deviation off the
    straight line in mm, peak tool rotation in degrees, overshoot in % of the step)."""
    directions = {"x": np.eye(3)[0], "y": np.eye(3)[1], "z": np.eye(3)[2],
                  "diagonal": np.ones(3) / np.sqrt(3.0)}
    rows = []
    for robot in robots:
        for form in forms:
            for name, direction in directions.items():
                response = step_response(robot, distance, direction, kp, 1.0, duration,
                                         lambda_form=form)
                m = step_metrics(response, distance)
                rows.append({"robot": robot, "lambda_form": form, "direction": name,
                             "off_line_mm": 1e3 * m["max_off_line_m"],
                             "rotation_deg": m["max_rotation_deg"],
                             "overshoot_pct": m["overshoot_pct"],
                             "final_error_mm": 1e3 * m["final_error_m"]})
    return pd.DataFrame(rows)


def gain_grid(robot: str, kps, zetas, distance: float = 0.1, duration: float = 2.0) -> pd.DataFrame:
    """Step metrics over a grid of stiffness x damping ratio (one row per pair)."""
    rows = []
    for kp in kps:
        for zeta in zetas:
            metrics = step_metrics(step_response(robot, distance, 0, kp, zeta, duration), distance)
            rows.append({"kp": kp, "zeta": zeta, **metrics})
    return pd.DataFrame(rows)


def torque_trace(robot: str, action_space: str, actions: np.ndarray,
                 interpolate: bool = True) -> pd.DataFrame:
    """Joint torques at every physics step for a sequence of policy actions (one row each)."""
    c = free_space_controller(robot, action_space, interpolate=interpolate)
    rows = []
    for i, action in enumerate(actions):
        a = c.space.validate(action)
        for k in range(c.n_substeps):
            c.substep(k, lambda s: c.space.plan(a, s))
            rows.append({"t": (i * c.n_substeps + k) * PHYSICS_TIMESTEP,
                         **{f"tau{j + 1}": float(v) for j, v in enumerate(c.last_torque)}})
    return pd.DataFrame(rows)


def pressing_study(depths=(0.005, 0.01, 0.02, 0.04, 0.08), stiffness_z=(100.0, 300.0),
                   seeds=(0, 1, 2, 3), robot: str = "panda"):
    """How hard pressing pays: :func:`vicesbook.tasks.wiping.scripted_policy` (privileged: it
    knows the table height) on ``vices`` with the low-dimensional observation, pressing
    ``depth`` m below the surface with z stiffness ``kz`` (1/s^2). One row per episode: wiped
    fraction, control steps, mean and 95th-percentile force in contact (N), the wiping reward
    (elements and completion bonus) and what each force-penalty form charges over the
    episode."""
    rows = []
    for depth in depths:
        for kz in stiffness_z:
            for seed in seeds:
                env = make("wiping", robot, "vices", seed=seed, observation="lowdim")
                ts = env.reset()
                wipe, paid = 0.0, {"lineage": 0.0, "excess": 0.0}
                while not ts.last():
                    ts = env.step(scripted_policy(env, press_depth=depth, stiffness_z=kz))
                    terms = env.task.step_record().reward_terms
                    wipe += terms.get("wipe", 0.0) + terms.get("complete", 0.0)
                    for form, value in force_penalties(
                            env.task.meters.forces[-env.task.controller.n_substeps:]).items():
                        paid[form] += value
                m = env.task.meters
                rows.append({"depth_cm": 100 * depth, "stiffness_z": kz, "seed": seed,
                             "wiped": m.success, "steps": m.steps,
                             "force_mean_contact": m.force_mean_contact,
                             "force_p95": m.force_p95, "wipe_reward": wipe,
                             "penalty_lineage": paid["lineage"],
                             "penalty_excess": paid["excess"]})
                env.close()
    return pd.DataFrame(rows)
