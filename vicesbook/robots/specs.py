"""Robot specifications: every number the simulation uses for an arm, with its unit and source.

Arms: the paper's Panda and Sawyer, and IIWA, UR5e (6 joints), Kinova3 (Gen3), Jaco, xArm7.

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

from dataclasses import dataclass, replace

from vicesbook.constants import PAYLOAD

import numpy as np


@dataclass(frozen=True)
class ArmSpec:
    """Static description of one arm model.

    Attributes:
        name: registry name (``panda``, ``sawyer``, ``iiwa``, ``ur5e``, ``kinova3``, ``jaco``,
            ``xarm7``).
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
        continuous_joint_range: (low, high), rad, given to the joints the MJCF leaves unlimited
            (None: none are changed). Kinova's Gen3 model has four continuous joints with no
            range; the task code's joint-limit checks, start noise and IK need a finite one.
        collision_group: the MJCF geom group of the arm's collision geoms (0; the xArm7 model
            has one set of meshes, in group 1, that both render and collide).
        real_proxy: None for every simulated arm; for the sim-to-real stand-in ``panda_real``
            the :class:`RealProxySpec` of its perturbations (see ``PANDA_REAL``).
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
    continuous_joint_range: tuple[float, float] | None = None
    collision_group: int = 0
    real_proxy: "RealProxySpec | None" = None

    @property
    def dof(self) -> int:
        return len(self.joints)


@dataclass(frozen=True)
class RealProxySpec:
    """How the sim-to-real stand-in ``panda_real`` differs from the Panda the policies trained on
    (the paper's real-robot wiping, section V-C). Only ``panda_real`` has one: every
    other arm's physics and controller are untouched.

    Attributes:
        nominal: the arm the controller believes it drives (its dynamics model: the masses and
            inertias the controller's M(q) and h(q, qdot) come from, and its torque limits).
        mass_seed: seeds the link mass and inertia perturbation (fixed: every ``panda_real`` is
            the same "real robot").
        mass_range: each link's mass and each of its principal inertias is multiplied by its
            own factor drawn from U(1 - mass_range, 1 + mass_range).
        damping_factor, friction_factor: the joints' viscous damping and dry friction are this
            many times the nominal model's (already applied in ``PANDA_REAL``'s numbers).
        latency_substeps: the torque computed at physics substep k is applied at substep
            k + latency_substeps (2 ms each).
        torque_noise_std: zero-mean Gaussian noise added to each applied joint torque, N m.
        encoder_noise_std: Gaussian noise on each joint position the controller reads, rad.
        velocity_noise_std: Gaussian noise on each joint velocity the controller reads, rad/s.
        safety_stop_force: the contact force (the meters' F, N) above which the robot stops and
            the episode ends (the payload; the paper's real experiment had the same stop).
        safety_stop_window: s; the stop compares the contact force averaged over the last
            ``safety_stop_window`` of physics (a moving average of the 2 ms samples, zeros
            where there is no contact) with ``safety_stop_force``. The default, one 2 ms sample,
            is the rule every sim-to-real run so far used; a real robot's collision reflex reads
            a filtered estimate of the external force, not one sample (see
            ``[tranche2.sim_to_real]`` in ``data/campaign/plan.toml``).
        brake_damping: joint damping of the stopped robot, N m s/rad (it then holds gravity
            and damps its motion until the control step ends).
    """

    nominal: str = "panda"
    mass_seed: int = 2019
    mass_range: float = 0.15
    damping_factor: float = 4.0
    friction_factor: float = 4.0
    latency_substeps: int = 2
    torque_noise_std: tuple[float, ...] = (0.2, 0.2, 0.2, 0.2, 0.05, 0.05, 0.05)
    encoder_noise_std: float = 2e-4
    velocity_noise_std: float = 5e-3
    safety_stop_force: float = PAYLOAD
    safety_stop_window: float = 0.002
    brake_damping: float = 10.0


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

# --- More arms: the other robosuite 1.5.2 manipulators, set up the same way ------------
# Damping and friction loss: robosuite 1.5.2's run-time values, i.e. the MJCF's own where it has
# one (``RobotModel.__init__`` sets 0.1 N m s/rad and 0.1 N m only where the MJCF has none:
# ``force=False``), overridden where the robot class forces one (``XArm7.__init__`` damping).
# Armature: 0.1 kg m^2 on every joint as for the Panda and Sawyer (the MJCFs have none; robosuite's
# run-time 5 / (i + 1) kg m^2 is not used, see the module docstring). The light wrists of these
# arms (UR5e wrist 3: 0.19 kg, Jaco and Kinova3 wrists 0.46-0.68 kg, xArm7 link 7: 0.17 kg) are
# lighter than the Sawyer's 0.33 kg link 6 only on the last link; 0.1 kg m^2 keeps every joint's
# M_ii >= 0.1 kg m^2 as there, and the physics tests (Lambda, gravity hold, step response,
# tests/test_more_arms.py) pass with it at 2 ms. Home poses: robosuite's ``init_qpos``.
# ``tool_mount_quat``: R_mount = R_flange(home)^T diag(1, -1, -1), as for the Panda and Sawyer.
TWO_PI = 2.0 * np.pi

IIWA = ArmSpec(
    name="iiwa",
    xml="robots/iiwa/robot.xml",
    joints=tuple(f"joint_{i}" for i in range(1, 8)),
    hand_body="right_hand",
    home_qpos=(0.0, 0.65, 0.0, -1.89, 0.0, 0.6, 0.0),  # rad, robosuite IIWA.init_qpos
    damping=(0.1,) * 7,  # N m s/rad, robosuite MJCF (every joint 0.1)
    frictionloss=(0.1,) * 7,  # N m, robosuite RobotModel default (the MJCF has none)
    armature=ARMATURE,
    # N m, KUKA LBR iiwa 7 R800 brochure (the MJCF's cited source; its motors use the same):
    # 176 A1-A2, 110 A3-A5, 40 A6-A7
    datasheet_torque_limits=(176.0, 176.0, 110.0, 110.0, 110.0, 40.0, 40.0),
    tool_mount_quat=(1.0, 0.0, -0.000796, 0.0),
)

UR5E = ArmSpec(
    name="ur5e",
    xml="robots/ur5e/robot.xml",
    joints=("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
            "wrist_2_joint", "wrist_3_joint"),
    hand_body="right_hand",
    home_qpos=(-0.47, -1.735, 2.48, -2.275, -1.59, -1.991),  # rad, robosuite UR5e.init_qpos
    damping=(0.001,) * 6,  # N m s/rad, robosuite MJCF (every joint 0.001)
    frictionloss=(0.01,) * 6,  # N m, robosuite MJCF (every joint 0.01)
    armature=(0.1,) * 6,
    # N m, Universal Robots "max joint torques" article (the MJCF's cited source): size-3 joints
    # (base, shoulder, elbow) 150, size-1 wrists 28; the motors use the same
    datasheet_torque_limits=(150.0, 150.0, 150.0, 28.0, 28.0, 28.0),
    tool_mount_quat=(0.999441, -0.000117, 0.022542, -0.024693),
)

KINOVA3 = ArmSpec(
    name="kinova3",
    xml="robots/kinova3/robot.xml",
    joints=tuple(f"Actuator{i}" for i in range(1, 8)),
    hand_body="right_hand",
    home_qpos=(0.0, 0.65, 0.0, 1.89, 0.0, 0.6, -np.pi / 2),  # rad, robosuite Kinova3.init_qpos
    damping=(0.1, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01),  # N m s/rad, robosuite MJCF
    frictionloss=(0.1,) * 7,  # N m, robosuite RobotModel default (the MJCF has none)
    armature=ARMATURE,
    # N m: robosuite's motors, which its MJCF says are "pulled directly from" the Kinova Gen3
    # user guide (UG-014, p. 24): 32 on joints 1-5, 13 on joints 6-7. Not checked against the
    # guide here, so the datasheet option equals the model's.
    datasheet_torque_limits=(32.0, 32.0, 32.0, 32.0, 32.0, 13.0, 13.0),
    tool_mount_quat=(1.0, -0.000008, -0.000796, -0.000002),
    # joints 1, 3, 5, 7 are continuous (no range in the MJCF): +-2 pi like robosuite's UR5e, Jaco
    # and xArm7 continuous joints
    continuous_joint_range=(-TWO_PI, TWO_PI),
)

JACO = ArmSpec(
    name="jaco",
    xml="robots/jaco/robot.xml",
    joints=tuple(f"j2s7s300_joint_{i}" for i in range(1, 8)),
    hand_body="right_hand",
    home_qpos=(3.192, 3.68, 0.0, 1.17, 0.05, 3.76, 3.142),  # rad, robosuite Jaco.init_qpos
    damping=(0.1, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01),  # N m s/rad, robosuite MJCF
    frictionloss=(0.01,) * 7,  # N m, robosuite MJCF (every joint 0.01)
    armature=ARMATURE,
    # N m: robosuite's motors, from the Kinova KA-75+ / KA-58 actuator spec sheet its MJCF cites
    # (30.5 on joints 1-5, 6.8 on joints 6-7). Not checked against the sheet here, so the
    # datasheet option equals the model's.
    datasheet_torque_limits=(30.5, 30.5, 30.5, 30.5, 30.5, 6.8, 6.8),
    tool_mount_quat=(0.99986, 0.014789, -0.006217, -0.004723),
)

XARM7 = ArmSpec(
    name="xarm7",
    xml="robots/xarm7/robot.xml",
    joints=tuple(f"joint{i}" for i in range(1, 8)),
    hand_body="right_hand",
    # rad, robosuite XArm7.init_qpos
    home_qpos=(0.0, 0.0, 0.0, 0.39 * np.pi, 0.0, 0.39 * np.pi, 0.0),
    damping=(0.1, 0.1, 0.1, 0.1, 0.1, 0.01, 0.01),  # N m s/rad, robosuite XArm7.__init__ (forced)
    frictionloss=(1.0,) * 7,  # N m, robosuite MJCF (every joint 1)
    armature=ARMATURE,
    # N m: robosuite's motors (80 on every joint; the MJCF cites no source). No datasheet figure
    # is known here, so the datasheet option equals the model's.
    datasheet_torque_limits=(80.0,) * 7,
    tool_mount_quat=(0.0, 0.0, 0.0, 1.0),
    collision_group=1,
)

ARMS: dict[str, ArmSpec] = {spec.name: spec
                            for spec in (PANDA, SAWYER, IIWA, UR5E, KINOVA3, JACO, XARM7)}

# --- The sim-to-real proxy ---------------------------------------------------------------------
# ``panda_real``: the Panda model with the Franka datasheet torque limits as its motors' ctrlrange
# (87 N m on joints 1-4, 12 N m on joints 5-7: joint 5 drops from robosuite's 80 to 12), link
# masses and inertias perturbed +-15 % (seed 2019), joint damping and friction 4 x the Panda's,
# 4 ms actuation latency, torque and encoder noise, and a safety stop above the 40 N payload
# (see RealProxySpec and vicesbook.control.real_proxy). Not in ARMS (the simulated arms the
# transfer matrix covers): a stand-in for the real robot, looked up by arm_spec like any arm.
REAL_PROXY = RealProxySpec()
PANDA_REAL = replace(
    PANDA, name="panda_real",
    damping=tuple(REAL_PROXY.damping_factor * d for d in PANDA.damping),
    frictionloss=tuple(REAL_PROXY.friction_factor * f for f in PANDA.frictionloss),
    real_proxy=REAL_PROXY,
)
PROXY_ARMS: dict[str, ArmSpec] = {PANDA_REAL.name: PANDA_REAL}


def arm_spec(name: str) -> ArmSpec:
    """Look up an arm (or the sim-to-real proxy) by name, with an error that lists the valid
    names."""
    try:
        return ARMS[name] if name in ARMS else PROXY_ARMS[name]
    except KeyError:
        raise ValueError(f"unknown robot {name!r}; choose one of {', '.join(ARMS)} (or the "
                         f"sim-to-real proxy {', '.join(PROXY_ARMS)})") from None
