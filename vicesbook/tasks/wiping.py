"""Surface wiping (paper, section V-C): wipe a continuous stain off a table of unknown height.

Scene (relative to the wiping tool's home pose, so that every arm sees the same task):

* a table whose top lies ``U(TABLE_DROP)`` = 4-10 cm below the pad at home, drawn each episode
  and not observed; its sliding friction, along both tangent axes, is drawn from U(0.1, 1.0)
  (paper) and set on the pad geom each episode too: the pad has the higher contact priority, so
  its softness and this friction govern the pad-table contact;
* a stain of ``N_ELEMENTS`` thin (1 mm) discs of radius ``ELEMENT_RADIUS``, laid as a random
  continuous curve (steps of ``ELEMENT_SPACING``, smooth random heading) on the table top; an
  element is wiped (and disappears) when the pad *presses*: the pad's normal force on the table,
  averaged over the check window of ``WIPE_CHECK_EVERY`` = 5 physics steps (10 ms), is at least
  ``WIPE_FORCE_THRESHOLD``, and the element's centre lies under the pad's 8 x 8 cm face. A pad
  that hovers, grazes or rests lightly wipes nothing (the paper: "the agent needs to press the
  tool against the surface so as to be able to wipe elements");
* the soft pad of :class:`vicesbook.robots.WipingTool` (force grows with penetration);
* the start pose is randomised: the pad starts ``U(-START_XY, START_XY)`` around its home
  position in x and y, same height and orientation, placed by inverse kinematics from the home
  pose plus ``N(0, start_noise^2)`` joint noise (so the arm's posture varies too).

Reward per control step (terms in ``task.last_reward_terms``):

* ``wipe``: ``WIPE_REWARD`` per element wiped in the step;
* ``complete``: ``COMPLETION_BONUS`` once, when the last element is wiped (the episode ends);
* ``contact``: ``CONTACT_REWARD`` x the fraction of the step's 25 physics steps in which the pad
  touches the table (any contact force);
* ``force`` (``force_penalty="lineage"``, the default): ``-FORCE_PER_NEWTON`` x the step's
  time-averaged force over the payload, ``mean_k F_k [F_k > 40 N]`` over the 25 physics steps k,
  F the summed contact-force magnitude of :mod:`vicesbook.tasks.meters`. This is the form of the
  paper's code lineage (its wiping environment subtracts ``excess_force_penalty_mul *
  total_force`` in every step whose force exceeds ``pressure_threshold_max``, 0.05 per N with 50
  per wiped element): the *whole* force is penalised once the threshold is exceeded, 0.001 per
  N in our units of 1 per element, per step. The threshold is a parameter there (robosuite's
  Wipe: 60 N); here it is the paper's 40 N payload. Holding 41 N costs 0.041 a step, 60 N 0.06;
  anything up to the payload costs nothing. ``force_weight`` sets the coefficient of either
  form: the reproduction campaign uses 0.004 per N (``data/campaign/plan.toml`` says why: at
  0.001 the penalty is a few % of the return, and the vices proof pressed at ~53 N, like the
  old form). ``force_penalty="excess"`` is this project's earlier
  form, ``-FORCE_WEIGHT`` x ``mean_k max(0, F_k - 40 N) / 40 N`` (0.05: 41 N costs 0.00125 a
  step, 60 N 0.025): 33 times weaker just above the payload, so weak that the first vices proof
  learned to press with a mean of 62 N in contact (the door keeps this form).
  Checkpoints written before ``force_penalty`` existed were trained with ``excess`` and are
  loaded as such (:data:`vicesbook.experiments.rundir.LEGACY_TASK_DEFAULTS`);
* ``unsafe``: ``-UNSAFE_PENALTY`` at a joint limit or an arm-link (non-tool) contact with the
  table, and the episode terminates;
* ``diverged``: ``-DIVERGENCE_PENALTY`` = ``-UNSAFE_PENALTY`` if the physics diverges (the episode
  ends and counts as a failure, see :mod:`vicesbook.tasks.meters`).

Success (paper): the fraction of elements wiped.

Observations: ``image``, 48x48x3 RGB (uint8) from a fixed camera above the table, rendered with
cheap settings (collision geoms only, no shadows or reflections: ~3 ms a frame on a software
rasteriser, against ~200 ms with the default visual settings), plus the
end-effector pose and velocity; ``observation="lowdim"`` replaces the image with the stain
elements' positions relative to the pad (x, y per element) and their wiped flags. That is
privileged information the paper's agent does not have (it sees only the image): ``lowdim`` is
an ablation for cheap sensitivity checks and scripted references, not the paper's task.
``joint_observations=True`` adds ``joint_pos`` / ``joint_vel`` (also an ablation: the paper
observes only the end effector).

Fixed-impedance end-effector spaces and the wrist limit: pressing with a zero rotation delta,
``ee_low`` / ``ee_medium`` / ``ee_high`` tilt the pad under the table's friction by 22-32 degrees
and drive the Panda's joint 6 into its limit (3.752 rad) within 28-83 steps, which ends the
episode. That is the goal convention, not the physics: the orientation goal is relative to the
*measured* pose (paper, eq. 5, and its lineage), so a zero delta re-anchors the goal at every
step wherever friction has turned the tool, and the stiffness only resists the tilt within one
step. A policy that commands the rotation back (``delta_ori`` towards the home orientation, which
it observes in ``ee_ori``) keeps the tilt under 5 degrees and the wrist off its limit in all
three fixed spaces (measured: 100 % wiped on seeds 0 and 1 with ee_medium and ee_high). We keep
the paper's convention: holding the tool level is part of what a fixed-impedance agent must
learn, and :func:`scripted_policy` does it.
"""

from __future__ import annotations

import numpy as np
from dm_control import composer, mjcf
from dm_control.composer.observation import observable

from vicesbook.control.ik import solve_ik
from vicesbook.control.operational import orientation_error
from vicesbook.robots.tools import pad_solref
from vicesbook.constants import PAYLOAD
from vicesbook.tasks.base import START_NOISE, ControlledTask, joint_observables
from vicesbook.tasks.meters import ContactForceMeter
from vicesbook.tasks.wiping_camera import (IMAGE_PIPELINES, REAL_CAMERA_SHIFT, REAL_CAMERA_TURN,
                                           WipingCamera, _AgentImage)
from vicesbook.tasks.settings import PRESETS, resolve_settings

N_ELEMENTS = 30
ELEMENT_RADIUS = 0.015  # m
ELEMENT_HALF_HEIGHT = 0.0005  # m: 1 mm thick (paper)
ELEMENT_SPACING = 0.015  # m between consecutive element centres (overlapping: continuous)
STAIN_BOX = 0.12  # m: the stain stays within +-STAIN_BOX of the table centre in x and y
TABLE_HALF = (0.25, 0.3, 0.02)  # m: table top half sizes
TABLE_OFFSET_X = 0.05  # m: table centre in front of the pad's home position
TABLE_DROP = (0.04, 0.10)  # m: table top below the pad's home height
FRICTION = (0.1, 1.0)  # sliding friction range (paper)
START_XY = 0.05  # m
PAD_HALF = 0.04  # m: half side of the pad's face (see WipingTool)
WIPE_CHECK_EVERY = 5  # physics steps
# N: the pad's mean normal force over a check window needed to wipe. A quarter of the 40 N
# payload and about half of what the scripted pressing reference applies in contact (19-29 N on
# the Sawyer and the Panda, seed 0; the paper's VICES agents pressed with a 28 N mean), and 3-8
# times a light touch: ee_low, whose spring can push at most kp Lambda delta = 10 1/s^2 x ~5 kg x
# 0.03 m, rests on the table at 1-3 N, which wipes nothing here (a contact rule without this
# threshold let it wipe 47-77 %: CHANGELOG.md), and a light-touch VICES policy pressed ~5 N.
WIPE_FORCE_THRESHOLD = 10.0
WIPE_REWARD = 1.0
COMPLETION_BONUS = 10.0
CONTACT_REWARD = 0.01
FORCE_PENALTIES = ("lineage", "excess")
FORCE_PER_NEWTON = 0.001  # 1/N per step, force_penalty="lineage": 0.05 / 50 of the lineage
FORCE_WEIGHT = 0.05  # per payload of excess per step, force_penalty="excess"
UNSAFE_PENALTY = 10.0
LINEAGE_PRESSING_PER_NEWTON = 0.01  # the authors' pressing reward: wipe_contact_reward + 0.01 |F|
PAPER_TEXT = PRESETS["wiping"]["paper_text"]
DIVERGENCE_PENALTY = UNSAFE_PENALTY  # the harshest termination penalty of the task
TIME_LIMIT = 15.0  # s: 300 control steps
OBSERVATIONS = ("image", "lowdim")


class Table(composer.Entity):
    """A table top (box) with legs, and the stain's elements as thin visual discs on top."""

    def _build(self, name: str = "table") -> None:
        self._root = mjcf.RootElement(model=name)
        hx, hy, hz = TABLE_HALF
        self._top = self._root.worldbody.add(
            "geom", name="top", type="box", size=[hx, hy, hz], pos=[0, 0, -hz],
            rgba=[0.85, 0.85, 0.82, 1], priority=1, friction=[0.5, 0.005, 0.0001])
        for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            self._root.worldbody.add("geom", name=f"leg{i}", type="cylinder", size=[0.02, 0.4],
                                     pos=[sx * (hx - 0.03), sy * (hy - 0.03), -2 * hz - 0.4],
                                     rgba=[0.4, 0.3, 0.25, 1], contype=0, conaffinity=0, group=1)
        self._elements = [
            self._root.worldbody.add(
                "geom", name=f"stain{i}", type="cylinder",
                size=[ELEMENT_RADIUS, ELEMENT_HALF_HEIGHT], pos=[0, 0, ELEMENT_HALF_HEIGHT],
                rgba=[0.15, 0.35, 0.85, 1], contype=0, conaffinity=0, group=0)
            for i in range(N_ELEMENTS)
        ]
        self._camera = self._root.worldbody.add(
            "camera", name="top_view", pos=[-0.05, 0, 0.75], xyaxes=[0, -1, 0, 1, 0, 0], fovy=45)

    @property
    def mjcf_model(self):
        return self._root

    @property
    def top(self):
        return self._top

    @property
    def elements(self):
        return self._elements

    @property
    def camera(self):
        return self._camera


def random_stain(random_state: np.random.RandomState, n: int = N_ELEMENTS) -> np.ndarray:
    """A continuous random curve of n points (x, y) within +-STAIN_BOX, relative to the table."""
    points = np.zeros((n, 2))
    points[0] = random_state.uniform(-0.5 * STAIN_BOX, 0.5 * STAIN_BOX, size=2)
    heading = random_state.uniform(-np.pi, np.pi)
    for i in range(1, n):
        heading += random_state.normal(0.0, 0.35)
        step = ELEMENT_SPACING * np.array([np.cos(heading), np.sin(heading)])
        nxt = points[i - 1] + step
        for axis in range(2):  # reflect at the box's walls
            if abs(nxt[axis]) > STAIN_BOX:
                step[axis] = -step[axis]
                heading = np.arctan2(step[1], step[0])
                nxt = points[i - 1] + step
        points[i] = nxt
    return points


class SurfaceWiping(WipingCamera, ControlledTask):
    """Surface wiping with the soft wiping tool."""

    def __init__(self, robot: str = "panda", action_space: str = "vices",
                 observation: str = "image", time_limit: float | None = None,
                 action_space_options: dict | None = None, profile=None,
                 start_noise: float = START_NOISE, joint_observations: bool = False,
                 image_pipeline: str = "sim", table_drop: float | None = None,
                 table_friction: float | None = None,
                 start_offset: tuple[float, float] | None = None,
                 force_penalty: str | None = None, force_weight: float | None = None,
                 settings=None) -> None:
        # settings: "paper_text" (default), "lineage" or a WipingSettings
        # (vicesbook.tasks.settings); force_penalty / force_weight are the paper_text force
        # penalty's options (force_penalty None: "lineage"), which settings with their own
        # penalty form (lineage: over_max) do not take
        self.settings = resolve_settings("wiping", settings)
        if self.settings.force_penalty != "task_option" and (force_penalty is not None
                                                              or force_weight is not None):
            raise ValueError(f"force_penalty / force_weight are the paper_text penalty's options; "
                             f"the {self.settings.name} settings charge force by their own "
                             f"force_penalty={self.settings.force_penalty!r} and force_weight="
                             f"{self.settings.force_weight} (change them with settings=...)")
        force_penalty = "lineage" if force_penalty is None else force_penalty
        if force_penalty not in FORCE_PENALTIES:
            raise ValueError(f"unknown force_penalty {force_penalty!r}; choose one of "
                             f"{', '.join(FORCE_PENALTIES)}")
        if force_weight is not None and not (np.isfinite(force_weight) and force_weight >= 0):
            raise ValueError(f"force_weight must be a finite number >= 0 (None: the form's "
                             f"default), got {force_weight!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"unknown observation {observation!r}; choose one of "
                             f"{', '.join(OBSERVATIONS)}")
        if image_pipeline not in IMAGE_PIPELINES:
            raise ValueError(f"unknown image_pipeline {image_pipeline!r}; choose one of "
                             f"{', '.join(IMAGE_PIPELINES)}")
        # image_pipeline: "sim" (the agent's render) or "real_proxy" (the paper's sim-to-real
        # composite, see REAL_*). table_drop (m), table_friction and start_offset (m, the pad's
        # x, y start offset from home) fix what is otherwise drawn each episode (the draws are
        # still made, so the stain of a seed is the same either way): the sim-to-real protocol
        # runs every trial on one table from one start.
        self.observation = observation
        self.force_penalty = force_penalty
        # force_weight: the penalty's coefficient (None: FORCE_PER_NEWTON for lineage,
        # FORCE_WEIGHT for excess), a sensitivity knob; the campaign uses the defaults
        self.force_weight = (float(force_weight) if force_weight is not None else
                             FORCE_PER_NEWTON if force_penalty == "lineage" else FORCE_WEIGHT)
        self.image_pipeline = image_pipeline
        self.fixed_table_drop = table_drop
        self.fixed_friction = table_friction
        self.fixed_start_offset = None if start_offset is None else np.asarray(start_offset, float)
        self.joint_observations = joint_observations
        self.wiped = np.zeros(N_ELEMENTS, bool)
        self.stain_xy = np.zeros((N_ELEMENTS, 2))
        self._force_window_rule = self.settings.wipe_rule == "force_window"
        super().__init__(robot, action_space, tool="wiping_tool", time_limit=time_limit,
                         terminate_on_joint_limit=True, action_space_options=action_space_options,
                         profile=profile, start_noise=start_noise)

    def _build_scene(self) -> None:
        self.table = Table()
        self._table_frame = self._arena.attach(self.table)
        # elliptic friction cones: the pad's softness must not depend on the sampled friction
        # (pyramidal cones scale the contact regulariser by mu^2 (1 + mu^2) / 2; see WipingTool)
        self._arena.mjcf_model.option.cone = "elliptic"
        if self.observation == "image":
            # cheap offscreen buffer for the agent's camera (4x multisampling costs ~2x the render time)
            self._arena.mjcf_model.visual.quality.offsamples = 0
        if self.image_pipeline == "real_proxy":  # the "real" camera, slightly moved
            c, s = np.cos(REAL_CAMERA_TURN), np.sin(REAL_CAMERA_TURN)
            base = np.array(self.table.camera.pos, dtype=float)
            self.table.mjcf_model.worldbody.add(
                "camera", name="real_view", pos=list(base + np.array(REAL_CAMERA_SHIFT)),
                xyaxes=[s, -c, 0, c, s, 0.01], fovy=45)

    DIVERGENCE_PENALTY = DIVERGENCE_PENALTY
    terminate_on_collision = True  # an arm-link contact with the table ends the episode

    def divergence_penalty(self) -> float:
        return float(max(DIVERGENCE_PENALTY, self.settings.unsafe_penalty))

    # leave the geoms outside the camera's view out of its scene: the same image, bit for bit,
    # the Panda's in 0.6 of the time (vicesbook.tasks.rendering); False renders every geom
    cull_outside_view = True

    def environment_geoms(self) -> list:
        return [self.table.top]

    def after_compile(self, physics, random_state) -> None:
        super().after_compile(physics, random_state)
        self._top = physics.bind(self.table.top)
        self._frame = physics.bind(self._table_frame)
        self._elements = physics.bind(self.table.elements)
        tool = self.arm.tool
        self._pad_id = physics.model.name2id(tool.mjcf_model.find("geom", "pad").full_identifier,
                                             "geom")
        self._pad_meter_geoms = [tool.mjcf_model.find("geom", "pad")]
        self._pad = physics.bind(self._pad_meter_geoms[0])
        # the pad's softness in N/m, whatever the arm (see vicesbook.robots.tools.pad_solref)
        self._pad.solref = pad_solref(float(physics.model.body_invweight0[self._pad.bodyid, 0]))
        self._pad_contact = ContactForceMeter(physics, self._pad_meter_geoms, [self.table.top])
        self._camera_id = physics.model.name2id(self.table.camera.full_identifier, "camera")
        self._renderer = None  # created on first use (an EGL context per task instance)
        self._real_renderer = None
        if self.image_pipeline == "real_proxy":
            self._real_camera_id = physics.model.name2id(
                self.table.mjcf_model.find("camera", "real_view").full_identifier, "camera")
        self._ee_home_quat = self.controller.home_state().ee_quat_world.copy()

    def _initialize_episode(self, physics, random_state) -> None:
        drop = random_state.uniform(*TABLE_DROP)
        if self.fixed_table_drop is not None:
            drop = float(self.fixed_table_drop)
        pad_face_home = self.ee_home  # the tcp is the pad's face centre
        self.table_height = pad_face_home[2] - drop
        center = pad_face_home[:2] + np.array([TABLE_OFFSET_X, 0.0])
        self._frame.pos = [center[0], center[1], self.table_height]
        self.friction = random_state.uniform(*FRICTION)
        if self.fixed_friction is not None:
            self.friction = float(self.fixed_friction)
        self._top.friction = [self.friction, 0.005, 0.0001]
        self._pad.friction = [self.friction, 0.005, 0.0001]  # the pad governs its contact
        self.stain_xy = center + random_stain(random_state)
        self._elements.pos = np.column_stack(
            (self.stain_xy - center, np.full(N_ELEMENTS, ELEMENT_HALF_HEIGHT)))
        self._elements.rgba = [0.15, 0.35, 0.85, 1]
        self.wiped = np.zeros(N_ELEMENTS, bool)
        self._wiped_before = 0
        self._window_normal = 0.0  # summed pad normal force in the current wipe-check window
        self.pad_normal_force = 0.0  # N, the last substep's
        self._pad_contact_substeps = 0
        start = self.ee_home + np.array([*random_state.uniform(-START_XY, START_XY, 2), 0.0])
        if self.fixed_start_offset is not None:
            start = self.ee_home + np.array([*self.fixed_start_offset, 0.0])
        if self.image_pipeline == "real_proxy":  # the "real" camera's pixel noise
            self._camera_rng = np.random.default_rng(int(random_state.randint(2**31)))
        physics.forward()
        solve_ik(self.controller, start, self._ee_home_quat)

    def pad_in_contact(self) -> bool:
        return self._pad_contact.any_contact()

    def _wipe_check(self, window_normal_force: float, pad_pos: np.ndarray,
                    pad_rot: np.ndarray) -> None:
        """Wipe the elements under the pad (its pose ``pad_pos``, ``pad_rot``) if it pressed hard
        enough over the window."""
        if window_normal_force < self.settings.wipe_threshold:
            return
        rel = np.column_stack((self.stain_xy - pad_pos[:2], np.zeros(N_ELEMENTS))) @ pad_rot
        under = (np.abs(rel[:, 0]) <= PAD_HALF) & (np.abs(rel[:, 1]) <= PAD_HALF)
        newly = under & ~self.wiped
        if newly.any():
            self.wiped |= newly
            rgba = np.array(self._elements.rgba)
            rgba[newly, 3] = 0.0
            self._elements.rgba = rgba

    def _pad_substep(self, k: int, total: float, normal: float, pad_pos, pad_rot) -> None:
        """The per-substep wiping logic: pad contact, force window, wipe check."""
        if k == 0:
            self._pad_contact_substeps = 0
        self.pad_normal_force = normal
        self._pad_contact_substeps += total > 0.0
        self._window_normal += normal
        if (k + 1) % WIPE_CHECK_EVERY == 0 and self._force_window_rule:
            self._wipe_check(self._window_normal / WIPE_CHECK_EVERY, pad_pos, pad_rot)
            self._window_normal = 0.0

    def control_substep(self, physics, k: int) -> None:
        super().control_substep(physics, k)
        total, normal = self._pad_contact.measure()
        data = physics.data
        self._pad_substep(k, total, normal, data.geom_xpos[self._pad_id],
                          data.geom_xmat[self._pad_id].reshape(3, 3))

    # the compiled period measures the pad's contact (meter 1) and records the pad's pose
    def _period_meters(self) -> list:
        return [self._pad_contact]

    def _period_geoms(self) -> list[int]:
        return [self._pad_id]

    def _after_period(self, physics, record, substeps: int) -> None:
        total, normal = record.force[1], record.normal[1]
        for k in range(substeps):
            self._pad_substep(k, float(total[k]), float(normal[k]), record.geom_pos[k, 0],
                              record.geom_mat[k, 0].reshape(3, 3))

    def _proximity_wipe(self, physics) -> None:
        """The proximity rule (settings ``wipe_rule="proximity"``, the authors' WipeForceEnv):
        with the pad touching the table now, wipe every element whose centre lies less than
        ``settings.proximity`` (2 cm) above the pad's face plane and inside its footprint."""
        if not self._pad_contact.any_contact():
            return
        site = physics.bind(self._arm.ee_site)  # the tcp: the pad's face centre
        rot = site.xmat.reshape(3, 3)
        elements = np.column_stack((self.stain_xy, np.full(N_ELEMENTS, self.table_height
                                                           + ELEMENT_HALF_HEIGHT)))
        rel = elements - site.xpos
        above = rel @ -rot[:, 2]  # the tool's z axis points out of the face, into the table
        inside = np.all(np.abs(rel @ rot[:, :2]) <= PAD_HALF, axis=1)
        newly = (above > 0.0) & (above < self.settings.proximity) & inside & ~self.wiped
        if newly.any():
            self.wiped |= newly
            rgba = np.array(self._elements.rgba)
            rgba[newly, 3] = 0.0
            self._elements.rgba = rgba

    def pad_force_now(self) -> float:
        """|F|: the norm of the net contact force between the pad and the table now (N), the
        wrist sensor's reading the authors' rewards use, once per control step."""
        return float(np.linalg.norm(self._pad_contact.net_force()))

    def _update_settings(self, physics) -> None:
        """``_update`` under any settings other than paper_text (lineage: the authors'
        WipeForceEnv reward, see WipingSettings)."""
        st = self.settings
        if st.wipe_rule == "proximity":
            self._proximity_wipe(physics)
        n_wiped = int(self.wiped.sum())
        newly = n_wiped - self._wiped_before
        self._wiped_before = n_wiped
        unsafe = self._joint_limit_now or self._collision_now
        terms = {"wipe": 0.0, "complete": 0.0, "contact": 0.0, "pressing": 0.0, "force": 0.0,
                 "unsafe": -st.unsafe_penalty if unsafe else 0.0}
        if unsafe and st.unsafe_replaces:
            self._terms = terms
            return
        terms["wipe"] = st.wipe_reward * newly
        terms["complete"] = st.completion_bonus if (newly and n_wiped == N_ELEMENTS) else 0.0
        terms["contact"] = (st.contact_reward * self._pad_contact_substeps
                            / self.controller.n_substeps)
        force = self.pad_force_now()
        if st.force_penalty == "over_max" and force > st.pressure_max:
            terms["force"] = -st.force_weight * force
        elif st.force_penalty == "task_option":
            terms["force"] = -self.force_weight * (self.step_meters.force_over
                                                   if self.force_penalty == "lineage"
                                                   else self.step_meters.force_excess)
        if st.pressing_reward > 0 and st.touch_threshold < force <= st.pressure_max:
            terms["pressing"] = st.pressing_reward + LINEAGE_PRESSING_PER_NEWTON * force
        self._terms = terms

    def _update(self, physics) -> None:
        if self.settings != PAPER_TEXT:
            self._update_settings(physics)
            return
        n_wiped = int(self.wiped.sum())
        newly = n_wiped - self._wiped_before
        self._wiped_before = n_wiped
        unsafe = self._joint_limit_now or self._collision_now
        self._terms = {
            "wipe": WIPE_REWARD * newly,
            "complete": COMPLETION_BONUS if (newly and n_wiped == N_ELEMENTS) else 0.0,
            "contact": CONTACT_REWARD * self._pad_contact_substeps / self.controller.n_substeps,
            "force": -self.force_weight * (self.step_meters.force_over if self.force_penalty == "lineage"
                                           else self.step_meters.force_excess),
            "unsafe": -UNSAFE_PENALTY if unsafe else 0.0,
        }

    def _reward(self, physics):
        return sum(self._terms.values()), self._terms

    def _success(self, physics) -> float:
        return float(self.wiped.mean())

    def _should_terminate(self, physics) -> bool:
        return bool(self._collision_now or self.wiped.all())

    def _extra_observables(self) -> dict:
        obs = joint_observables(self._arm) if self.joint_observations else {}
        if self.observation == "image":
            # the sim image declares its spec, so that composer does not render once more at
            # every reset to learn its shape; the real proxy keeps that render, whose pixel noise
            # draws are part of its recorded noise sequence
            obs["image"] = (_AgentImage(self.render_agent_image) if self.image_pipeline == "sim"
                            else observable.Generic(self.render_pipeline_image))
            return obs

        def stain(physics):
            pad = physics.data.geom_xpos[self._pad_id][:2]
            return (self.stain_xy - pad).ravel()

        obs.update(stain_xy=observable.Generic(stain),
                   stain_wiped=observable.Generic(lambda physics: self.wiped.astype(float)))
        return obs


def scripted_policy(env, press_depth: float = 0.015, stiffness_z: float = 200.0,
                    stiffness_xy: float = 300.0, max_step: float = 0.03,
                    hold_orientation: bool = True):
    """Reference solution (privileged: it reads the stain and the table height): press down with
    a compliant z axis, then sweep the pad over the unwiped elements in stain order, commanding
    the tool's rotation back to its home orientation (``hold_orientation``; see the module note
    on the wrist limit). ``vices`` sets the stiffness per axis; the fixed ``ee_*`` spaces run the
    same motion at their preset stiffness."""
    task = env.task
    space = task.controller.space
    if space.name not in ("vices", "ee_low", "ee_medium", "ee_high"):
        raise ValueError("the scripted wiping solution needs an end-effector action space")
    state = task.controller.read_state()
    ee = state.ee_pos_world
    remaining = np.flatnonzero(~task.wiped)
    target_xy = task.stain_xy[remaining[0]] if remaining.size else ee[:2]
    delta = np.zeros(3)
    delta[:2] = np.clip(target_xy - ee[:2], -max_step, max_step)
    # aim below the surface: the pad's compliance and the z stiffness set the pressing force
    # descend gently (2 cm per step at most), then press press_depth below the surface
    delta[2] = np.clip(task.table_height - press_depth - ee[2], -max(0.02, press_depth), 0.05)
    values = {"delta_pos": delta}
    if hold_orientation:
        limit = space.field("delta_ori").high
        values["delta_ori"] = np.clip(orientation_error(task._ee_home_quat, state.ee_quat_world),
                                      -limit, limit)
    if space.name == "vices":
        values.update(stiffness=np.array([stiffness_xy, stiffness_xy, stiffness_z,
                                          150.0, 150.0, 150.0]), damping_ratio=1.0)
    return space.encode(**values)


def force_penalties(forces: np.ndarray) -> dict[str, float]:
    """What each ``force_penalty`` form charges for one control step's substep forces (N):
    ``{"lineage": ..., "excess": ...}``, both >= 0 (the reward term is minus these)."""
    f = np.asarray(forces, dtype=float)
    over = f > PAYLOAD
    return {"lineage": FORCE_PER_NEWTON * float(np.where(over, f, 0.0).mean()),
            "excess": FORCE_WEIGHT * float(np.where(over, f - PAYLOAD, 0.0).mean()) / PAYLOAD}

