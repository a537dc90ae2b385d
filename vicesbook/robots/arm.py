"""Arms under pure torque control as dm_control composer entities.

An :class:`Arm` loads robosuite's MJCF for the robot (meshes included), keeps its ``<motor>``
actuators (torque = ctrl, gear 1, limits from ``ctrlrange``), sets the joint dynamics of
:mod:`vicesbook.robots.specs`, and offers a ``tool_mount`` site on the flange. The end-effector
site ``ee_site`` is the mounted tool's ``tcp`` or, with no tool, the flange itself.
"""

from __future__ import annotations

import numpy as np
from dm_control import composer, mjcf

from vicesbook.robots.assets import robosuite_assets
from vicesbook.robots.specs import ArmSpec, arm_spec
from vicesbook.robots.tools import Tool, make_tool

PHYSICS_TIMESTEP = 0.002  # s: 500 Hz control, as in the paper (section V)
# implicitfast integrates joint damping implicitly (stable for any damping at 2 ms) at the cost of
# semi-implicit Euler; it is MuJoCo's recommended integrator for robots. robosuite used Euler.
INTEGRATOR = "implicitfast"


class Arm(composer.Entity):
    """A 6- or 7-DoF arm with torque actuators.

    Args:
        robot: registry name, one of :data:`vicesbook.robots.specs.ARMS`.
        tool: a :class:`Tool` instance, a tool name (``closed_gripper``, ``wiping_tool``) or None.
    """

    def _build(self, robot: str = "panda", tool: Tool | str | None = None) -> None:
        self._spec: ArmSpec = arm_spec(robot)
        # the pose set_home puts the arm in: the spec's nominal start unless a task changes it
        # (the lineage door's on_handle start), before the model is compiled
        self.home_qpos = tuple(float(x) for x in self._spec.home_qpos)
        self._mjcf_root = mjcf.from_path(str(robosuite_assets() / self._spec.xml))
        self._mjcf_root.model = self._spec.name
        self._joints = [self._mjcf_root.find("joint", j) for j in self._spec.joints]
        if self._spec.continuous_joint_range is not None:
            for joint in self._joints:
                if joint.range is None:
                    joint.limited = "true"
                    joint.range = list(self._spec.continuous_joint_range)
        for joint, damping, friction, armature in zip(
            self._joints, self._spec.damping, self._spec.frictionloss, self._spec.armature
        ):
            joint.damping = damping
            joint.frictionloss = friction
            joint.armature = armature
        by_joint = {a.joint.name: a for a in self._mjcf_root.find_all("actuator")}
        self._actuators = [by_joint[j.name] for j in self._joints]
        self.inertia_factors: dict[str, tuple[float, np.ndarray]] = {}
        if self._spec.real_proxy is not None:  # only the sim-to-real stand-in panda_real
            self._apply_real_proxy()
        # The first moving link touches its (world-welded) mount body at home in some models
        # (Sawyer: right_l0 against base_col); MuJoCo's parent filter skips world-welded parents.
        first = self._joints[0].parent
        self._mjcf_root.contact.add("exclude", name="mount_first_link", body1=first.parent,
                                    body2=first)
        hand = self._mjcf_root.find("body", self._spec.hand_body)
        # the flange site shares the tool mount's orientation: x forward, z down at home
        self._flange = hand.add("site", name="flange", size=[0.005], rgba=[0, 1, 0, 1], group=3,
                                quat=self._spec.tool_mount_quat)
        self._mount = hand.add("site", name="tool_mount", size=[0.001], group=3,
                               quat=self._spec.tool_mount_quat)
        self._tool: Tool | None = None
        if tool is not None:
            self.attach_tool(make_tool(tool) if isinstance(tool, str) else tool)

    def _apply_real_proxy(self) -> None:
        """panda_real: the datasheet torque limits as the motors' ctrlrange, and every link's
        mass and principal inertias scaled by seeded factors in 1 +- ``mass_range``
        (``inertia_factors``: body name -> (mass factor, inertia factors); the nominal values
        are the MJCF's, kept in ``nominal_torque_limits`` and ``nominal_inertials``)."""
        proxy = self._spec.real_proxy
        self.nominal_torque_limits = np.array([a.ctrlrange[1] for a in self._actuators], float)
        for actuator, limit in zip(self._actuators, self._spec.datasheet_torque_limits):
            actuator.ctrllimited = "true"
            actuator.ctrlrange = [-limit, limit]
        rng = np.random.default_rng(proxy.mass_seed)
        lo, hi = 1.0 - proxy.mass_range, 1.0 + proxy.mass_range
        self.nominal_inertials: dict[str, tuple[float, np.ndarray]] = {}
        for body in self._mjcf_root.find_all("body"):
            inertial = body.inertial
            if inertial is None or not inertial.mass or inertial.diaginertia is None:
                continue
            f_mass, f_inertia = float(rng.uniform(lo, hi)), rng.uniform(lo, hi, size=3)
            diag = np.asarray(inertial.diaginertia, dtype=float)
            self.nominal_inertials[body.name] = (float(inertial.mass), diag.copy())
            self.inertia_factors[body.name] = (f_mass, f_inertia)
            inertial.mass = float(inertial.mass) * f_mass
            inertial.diaginertia = diag * f_inertia

    def attach_tool(self, tool: Tool) -> None:
        """Mount ``tool`` on the flange; its ``tcp`` becomes the end-effector site."""
        if self._tool is not None:
            raise ValueError(f"a tool is already mounted ({self._tool.mjcf_model.model})")
        self.attach(tool, self._mount)
        self._tool = tool

    @property
    def mjcf_model(self):
        return self._mjcf_root

    @property
    def spec(self) -> ArmSpec:
        return self._spec

    @property
    def name(self) -> str:
        return self._spec.name

    @property
    def joints(self) -> list:
        return self._joints

    @property
    def actuators(self) -> list:
        return self._actuators

    @property
    def tool(self) -> Tool | None:
        return self._tool

    @property
    def ee_site(self):
        """The site the end-effector controllers regulate (tool tcp, else flange)."""
        return self._tool.tcp_site if self._tool is not None else self._flange

    @property
    def base_body(self):
        return self._mjcf_root.find("body", "base")

    @property
    def torque_limits(self) -> np.ndarray:
        """Symmetric actuator torque limits, N m (robosuite MJCF ``ctrlrange``)."""
        return np.array([a.ctrlrange[1] for a in self._actuators], dtype=float)

    @property
    def collision_geoms(self) -> list:
        """The arm's own collision geoms (group ``spec.collision_group``, 0 but for the xArm7,
        that can collide: contype or conaffinity nonzero), without the tool's."""
        tool_geoms = set(self._tool.mjcf_model.find_all("geom")) if self._tool else set()
        group = self._spec.collision_group
        return [
            g for g in self._mjcf_root.find_all("geom")
            if g not in tool_geoms and (g.group in (None, group))
            and (g.contype != 0 or g.conaffinity != 0)
        ]

    def set_home(self, physics, qpos=None) -> None:
        """Put the arm at rest at ``qpos`` (default: ``home_qpos``, the nominal start
        configuration unless a task set another)."""
        qpos = np.asarray(self.home_qpos if qpos is None else qpos, dtype=float)
        physics.bind(self._joints).qpos = qpos
        physics.bind(self._joints).qvel = 0.0
        physics.bind(self._actuators).ctrl = 0.0


def free_space_model(robot: str = "panda", tool: Tool | str | None = None):
    """An MJCF world with only the arm (and its tool): for controller tests and benchmarks.

    Gravity is on, contacts are disabled (free space). Returns ``(arm, root)``; build physics with
    ``mjcf.Physics.from_mjcf_model(root)`` and use ``physics.model.ptr`` / ``physics.data.ptr``
    for raw MuJoCo calls.
    """
    root = mjcf.RootElement(model=f"{robot}_free_space")
    root.option.timestep = PHYSICS_TIMESTEP
    root.option.integrator = INTEGRATOR
    root.option.flag.contact = "disable"
    arm = Arm(robot=robot, tool=tool)
    root.attach(arm.mjcf_model)
    return arm, root
