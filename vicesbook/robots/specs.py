"""Robot specifications: every number the simulation uses for an arm, with its unit and source.

Torque limits come from the ``<motor ctrlrange>`` of robosuite's MJCF (robosuite 1.5.2). Franka's
datasheet gives 87 N m for Panda joints 1-4 and 12 N m for joints 5-7; robosuite, and hence the
VICES paper, use 80 N m for joints 1-5 and 12 N m for joints 6-7. Joint damping and friction loss
are the values robosuite 1.5.2 sets at run time (``RobotModel.__init__``, ``Panda.__init__``).

Armature (reflected rotor inertia) is *not* robosuite 1.5.2's run-time default of 5 / (i + 1)
kg m^2 (5 kg m^2 on joint 1): that makes the end effector weigh ~30 kg in operational space
(Lambda's translational diagonal at the Panda's home pose), so that a 5 cm error at kp = 150
already pushes with ~225 N. We use 0.1 kg m^2 on every joint (MuJoCo Menagerie's Panda value),
which gives translational Lambda of 10-19 kg (Panda; its robosuite link inertias are coarse,
0.05-0.4 kg m^2) and 5-9 kg (Sawyer) at the home pose with a tool. The MJCF files carry no
armature themselves; some is needed for the light Sawyer wrist (link 6: 0.33 kg) at 2 ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ArmSpec:
    """Static description of one arm model.

    Attributes:
        name: registry name (``panda``, ``sawyer``).
        xml: MJCF path relative to robosuite's ``models/assets`` folder.
        joints: the arm's hinge joint names in the MJCF, base to flange.
        hand_body: body at the flange where tools mount.
        home_qpos: nominal start configuration, rad (robosuite ``init_qpos``).
        damping: joint viscous damping, N m s / rad.
        frictionloss: joint dry friction, N m.
        armature: reflected rotor inertia added to each joint, kg m^2.
        datasheet_torque_limits: the manufacturer's rated joint torques, N m (the ``datasheet``
            option of a controller profile's ``torque_limits``; the motors' ctrlrange is the
            ``model`` option).
        tool_mount_quat: orientation (w x y z) of the tool mount in the flange frame, chosen so
            that at ``home_qpos`` every tool's frame is the same in the world: x forward (+x),
            z down. Tasks defined relative to the tool's home pose are then the same for every
            arm (computed from each arm's home flange orientation; checked by a test).
    """

    name: str
    xml: str
    joints: tuple[str, ...]
    hand_body: str
    home_qpos: tuple[float, ...]
    damping: tuple[float, ...]
    frictionloss: tuple[float, ...]
    armature: tuple[float, ...]
    datasheet_torque_limits: tuple[float, ...]
    tool_mount_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    @property
    def dof(self) -> int:
        return len(self.joints)


ARMATURE = (0.1,) * 7  # kg m^2, MuJoCo Menagerie franka_emika_panda (see the module docstring)

PANDA = ArmSpec(
    name="panda",
    xml="robots/panda/robot.xml",
    joints=tuple(f"joint{i}" for i in range(1, 8)),
    hand_body="right_hand",
    # rad, robosuite 1.5.2 Panda.init_qpos: flange pointing down, ~0.5 m in front of the base.
    home_qpos=(0.0, np.pi / 16, 0.0, -np.pi / 2 - np.pi / 3, 0.0, np.pi - 0.2, np.pi / 4),
    damping=(0.1, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01),  # N m s/rad, robosuite Panda.__init__
    frictionloss=(0.1,) * 7,  # N m, robosuite RobotModel default
    armature=ARMATURE,
    # N m, Franka Emika Panda datasheet: 87 on joints 1-4, 12 on joints 5-7 (robosuite: 80 x 5, 12 x 2)
    datasheet_torque_limits=(87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),
    tool_mount_quat=(0.997977, 0.000016, -0.063582, 0.000246),
)

SAWYER = ArmSpec(
    name="sawyer",
    xml="robots/sawyer/robot.xml",
    joints=tuple(f"right_j{i}" for i in range(7)),
    hand_body="right_hand",
    home_qpos=(0.0, -1.18, 0.0, 2.18, 0.0, 0.57, -1.57),  # rad, robosuite Sawyer.init_qpos
    damping=(0.1, 0.1, 0.1, 0.1, 0.1, 0.2, 0.1),  # N m s/rad, robosuite MJCF (j5, j6) and default 0.1
    frictionloss=(0.1,) * 7,  # N m, robosuite RobotModel default
    armature=ARMATURE,
    # N m, Rethink Robotics Sawyer hardware specification (peak): 80 J0-J1, 40 J2-J3, 9 J4-J6,
    # the same as robosuite's motors
    datasheet_torque_limits=(80.0, 80.0, 40.0, 40.0, 9.0, 9.0, 9.0),
    tool_mount_quat=(0.996230, 0.000035, -0.000393, 0.086756),
)

ARMS: dict[str, ArmSpec] = {spec.name: spec for spec in (PANDA, SAWYER)}


def arm_spec(name: str) -> ArmSpec:
    """Look up an arm by name, with an error that lists the valid names."""
    try:
        return ARMS[name]
    except KeyError:
        raise ValueError(f"unknown robot {name!r}; choose one of {', '.join(ARMS)}") from None
