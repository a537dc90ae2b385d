"""Surface wiping (paper, section V-C): wipe a continuous stain off a table of unknown height.

Scene (relative to the wiping tool's home pose, so that every arm sees the same task):

* a table whose top lies ``U(TABLE_DROP)`` = 4-10 cm below the pad at home, drawn each episode
  and not observed; its sliding friction, along both tangent axes, is drawn from U(0.1, 1.0)
  (paper) and governs the pad-table contact (the table geom has contact priority);
* a stain of ``N_ELEMENTS`` thin (1 mm) discs of radius ``ELEMENT_RADIUS``, laid as a random
  continuous curve (steps of ``ELEMENT_SPACING``, smooth random heading) on the table top; an
  element is wiped (and disappears) when the pad is in contact with the table and the element's
  centre lies under the pad's 8 x 8 cm face; checked every 5 physics steps (10 ms);
* the soft pad of :class:`vicesbook.robots.WipingTool` (force grows with penetration);
* the start pose is randomised: the pad starts ``U(-START_XY, START_XY)`` around its home
  position in x and y, same height and orientation (placed by inverse kinematics).

Reward per control step (terms in ``task.last_reward_terms``):

* ``wipe``: ``WIPE_REWARD`` per element wiped in the step;
* ``complete``: ``COMPLETION_BONUS`` once, when the last element is wiped (the episode ends);
* ``contact``: ``CONTACT_REWARD`` while the pad touches the table;
* ``force``: ``-FORCE_WEIGHT max(0, F - 40 N) / 40 N``, F the largest force in the step;
* ``unsafe``: ``-UNSAFE_PENALTY`` at a joint limit or an arm-link (non-tool) contact with the
  table, and the episode terminates.

Success (paper): the fraction of elements wiped.

Observations: ``image``, 48x48x3 RGB (uint8) from a fixed camera above the table, rendered with
the cheap settings of FACTS.md (collision geoms only, no shadows or reflections), plus the
end-effector pose and velocity; ``observation="lowdim"`` replaces the image with the stain
elements' positions relative to the pad (x, y per element) and their wiped flags.
"""

from __future__ import annotations

import mujoco
import numpy as np
from dm_control import composer, mjcf
from dm_control.composer.observation import observable

from vicesbook.control.ik import solve_ik
from vicesbook.tasks.base import PAYLOAD, ContactForceMeter, ControlledTask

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
WIPE_REWARD = 1.0
COMPLETION_BONUS = 10.0
CONTACT_REWARD = 0.01
FORCE_WEIGHT = 0.05
UNSAFE_PENALTY = 10.0
TIME_LIMIT = 15.0  # s: 300 control steps
IMAGE_SIZE = 48  # px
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


class SurfaceWiping(ControlledTask):
    """Surface wiping with the soft wiping tool."""

    def __init__(self, robot: str = "panda", action_space: str = "vices",
                 observation: str = "image", time_limit: float = TIME_LIMIT,
                 action_space_options: dict | None = None) -> None:
        if observation not in OBSERVATIONS:
            raise ValueError(f"unknown observation {observation!r}; choose one of "
                             f"{', '.join(OBSERVATIONS)}")
        self.observation = observation
        self.wiped = np.zeros(N_ELEMENTS, bool)
        self.stain_xy = np.zeros((N_ELEMENTS, 2))
        super().__init__(robot, action_space, tool="wiping_tool", time_limit=time_limit,
                         terminate_on_joint_limit=True, action_space_options=action_space_options)

    def _build_scene(self) -> None:
        self.table = Table()
        self._table_frame = self._arena.attach(self.table)
        if self.observation == "image":
            # cheap offscreen buffer for the agent's camera (FACTS.md: 4x multisampling x ~2)
            self._arena.mjcf_model.visual.quality.offsamples = 0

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
        self._pad_contact = ContactForceMeter(physics, self._pad_meter_geoms, [self.table.top])
        self._camera_id = physics.model.name2id(self.table.camera.full_identifier, "camera")
        self._renderer = None  # created on first use (an EGL context per task instance)
        self._ee_home_quat = self.controller.home_state().ee_quat_world.copy()

    def _initialize_episode(self, physics, random_state) -> None:
        drop = random_state.uniform(*TABLE_DROP)
        pad_face_home = self.ee_home  # the tcp is the pad's face centre
        self.table_height = pad_face_home[2] - drop
        center = pad_face_home[:2] + np.array([TABLE_OFFSET_X, 0.0])
        self._frame.pos = [center[0], center[1], self.table_height]
        self.friction = random_state.uniform(*FRICTION)
        self._top.friction = [self.friction, 0.005, 0.0001]
        self.stain_xy = center + random_stain(random_state)
        self._elements.pos = np.column_stack(
            (self.stain_xy - center, np.full(N_ELEMENTS, ELEMENT_HALF_HEIGHT)))
        self._elements.rgba = [0.15, 0.35, 0.85, 1]
        self.wiped = np.zeros(N_ELEMENTS, bool)
        self._wiped_before = 0
        self._substeps = 0
        start = self.ee_home + np.array([*random_state.uniform(-START_XY, START_XY, 2), 0.0])
        physics.forward()
        solve_ik(self.controller, start, self._ee_home_quat)

    def pad_in_contact(self) -> bool:
        return self._pad_contact.any_contact()

    def _wipe_check(self, physics) -> None:
        if not self.pad_in_contact():
            return
        pad_pos = physics.data.geom_xpos[self._pad_id]
        pad_rot = physics.data.geom_xmat[self._pad_id].reshape(3, 3)
        rel = np.column_stack((self.stain_xy - pad_pos[:2], np.zeros(N_ELEMENTS))) @ pad_rot
        under = (np.abs(rel[:, 0]) <= PAD_HALF) & (np.abs(rel[:, 1]) <= PAD_HALF)
        newly = under & ~self.wiped
        if newly.any():
            self.wiped |= newly
            rgba = np.array(self._elements.rgba)
            rgba[newly, 3] = 0.0
            self._elements.rgba = rgba

    def control_substep(self, physics, k: int) -> None:
        super().control_substep(physics, k)
        if (k + 1) % WIPE_CHECK_EVERY == 0:
            self._wipe_check(physics)

    def _update(self, physics) -> None:
        n_wiped = int(self.wiped.sum())
        newly = n_wiped - self._wiped_before
        self._wiped_before = n_wiped
        unsafe = self._joint_limit_now or self._collision_now
        self._terms = {
            "wipe": WIPE_REWARD * newly,
            "complete": COMPLETION_BONUS if (newly and n_wiped == N_ELEMENTS) else 0.0,
            "contact": CONTACT_REWARD if self.pad_in_contact() else 0.0,
            "force": -FORCE_WEIGHT * max(0.0, self.step_force_max - PAYLOAD) / PAYLOAD,
            "unsafe": -UNSAFE_PENALTY if unsafe else 0.0,
        }

    def _reward(self, physics):
        return sum(self._terms.values()), self._terms

    def _success(self, physics) -> float:
        return float(self.wiped.mean())

    def _should_terminate(self, physics) -> bool:
        return bool(self._collision_now or self.wiped.all())

    def render_agent_image(self, physics) -> np.ndarray:
        """The agent's 48x48 RGB view (cheap settings: collision geoms only, no shadows,
        reflections or skybox; MuJoCo's own renderer, ~20 % faster than dm_control's here)."""
        if self._renderer is None:
            self._renderer = mujoco.Renderer(physics.model.ptr, IMAGE_SIZE, IMAGE_SIZE)
            self._scene_option = mujoco.MjvOption()
            self._scene_option.geomgroup[:] = 0
            self._scene_option.geomgroup[0] = 1
        r = self._renderer
        r.update_scene(physics.data.ptr, camera=self._camera_id, scene_option=self._scene_option)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX):
            r.scene.flags[flag] = 0
        return r.render()

    def _extra_observables(self) -> dict:
        if self.observation == "image":
            return {"image": observable.Generic(self.render_agent_image)}

        def stain(physics):
            pad = physics.data.geom_xpos[self._pad_id][:2]
            return (self.stain_xy - pad).ravel()

        return {"stain_xy": observable.Generic(stain),
                "stain_wiped": observable.Generic(lambda physics: self.wiped.astype(float))}


def scripted_policy(env, press_depth: float = 0.015, stiffness_z: float = 100.0,
                    stiffness_xy: float = 300.0, max_step: float = 0.03):
    """Reference solution (privileged: it reads the stain and the table height): press down with
    a compliant z axis, then sweep the pad over the unwiped elements in stain order. ``vices``
    only: it sets the stiffness per axis."""
    task = env.task
    space = task.controller.space
    if space.name != "vices":
        raise ValueError("the scripted wiping solution needs the 'vices' action space")
    state = task.controller.read_state()
    ee = state.ee_pos_world
    remaining = np.flatnonzero(~task.wiped)
    target_xy = task.stain_xy[remaining[0]] if remaining.size else ee[:2]
    delta = np.zeros(3)
    delta[:2] = np.clip(target_xy - ee[:2], -max_step, max_step)
    # aim below the surface: the pad's compliance and the z stiffness set the pressing force
    delta[2] = np.clip(task.table_height - press_depth - ee[2], -0.02, 0.05)  # descend gently
    stiffness = np.array([stiffness_xy, stiffness_xy, stiffness_z, 150.0, 150.0, 150.0])
    return space.encode(delta_pos=delta, stiffness=stiffness, damping_ratio=1.0)
