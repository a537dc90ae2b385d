"""Controller profiles: the paper's controller exactly (``paper``), or ours (``vicesbook``).

Five choices decide how an action becomes a torque beyond the action space's own law. The paper
and its code (robosuite's ``vices_iros19`` lineage) made one set; this project departs from it in
each place where we think the departure is better. A reproduction must be able to run the paper's
law, so every choice is a field of one frozen :class:`ControllerProfile`, and the two presets name
the two sets:

===================== =============================== ==========================================
field                 ``paper``                       ``vicesbook``
===================== =============================== ==========================================
lambda_form           ``decoupled``                   ``full``
stiffness_scale       ``linear``                      ``log``
jdot                  False                           True
joint_velocity_gains  ``lineage`` (8 7 6 4 2 .5 .1)   ``inertia`` (M_ii(home) / 0.05 s)
torque_limits         ``model``                       ``model``
===================== =============================== ==========================================

``lambda_form`` (the end-effector inertia that scales the impedance law, paper eq. 5):

* ``decoupled``: ``Lambda_pos = (J_pos M^-1 J_pos^T)^-1`` and ``Lambda_ori = (J_ori M^-1
  J_ori^T)^-1``, inverted separately: the authors' code and robosuite 1.5.2 (``opspace_matrices``).
  Position and orientation are each decoupled internally but not from each other, so a pure
  position step rotates the tool and bends the path a few millimetres (notebook 01).
* ``blocks``: the diagonal 3x3 blocks of the full ``Lambda = (J M^-1 J^T)^-1``: the letter of the
  paper's eq. 5 (``J_pos^T Lambda_pos [...] + J_ori^T Lambda_ori [...]``), with the off-diagonal
  blocks dropped.
* ``full``: the full 6x6 Lambda, which decouples all six axes (Khatib 1987): a straight path.

``stiffness_scale``: how a normalised stiffness action in [-1, 1] maps onto [kp_min, kp_max].
``linear`` (the lineage) puts a = 0 at the midpoint (155 1/s^2 for VICES's [10, 300], about
ee_medium's 150); ``log`` puts it at the geometric mean (54.8) and makes equal action steps equal
stiffness ratios.

``jdot``: subtract ``Jdot qdot`` from the commanded end-effector acceleration (``mj_jacDot``).
The lineage neglects it; at 1 rad/s joint speeds it reaches ~3 m/s^2, more than ee_low commands.

``joint_velocity_gains``: ``lineage`` = kv (8, 7, 6, 4, 2, 0.5, 0.1) N m s/rad (robosuite
``vices_iros19`` joint-velocity config; on a 6-joint arm (8, 7, 4, 2, 0.5, 0.1), mapped by joint
role, see :func:`lineage_per_joint`); ``inertia`` = kv_i = M_ii(q_home) / T with T = 0.05 s,
so every joint reaches 63 % of a velocity step in ~T whatever its link inertia.

``torque_limits``: ``model`` = the MJCF motors' ctrlrange (robosuite's, hence the paper's: Panda
80 N m on joints 1-5); ``datasheet`` = the manufacturer's (Panda 87 N m joints 1-4, 12 N m joints
5-7). The controller saturates at the chosen limits.

The bias torque. Every joint-space law here adds the bias torque h(q, qdot) (gravity and
Coriolis, MuJoCo's ``qfrc_bias``) to its output, as the end-effector laws do, although the
paper's equations 2-4 write none. The authors' code does the same: their arm environment sends
``ctrl = qfrc_bias + torques`` for every controller (``SawyerEnv._pre_action`` with
``use_osc_controller``, the robosuite vices_iros19 fork), so no profile field is needed to run
their law; the notebooks' derivations say so where they drop h.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

LAMBDA_FORMS = ("decoupled", "blocks", "full")
STIFFNESS_SCALES = ("linear", "log")
JOINT_VELOCITY_GAINS = ("lineage", "inertia")
TORQUE_LIMITS = ("model", "datasheet")

# N m s/rad, the joint-velocity gains of the robosuite vices_iros19 branch's controller config
LINEAGE_JOINT_VELOCITY_KV = (8.0, 7.0, 6.0, 4.0, 2.0, 0.5, 0.1)

# The lineage's per-joint numbers are for 7-joint arms. For a 6-joint arm (UR5e: base, shoulder,
# elbow, three wrist joints) they are mapped by joint role: the 7-joint arms' joint 3 (the
# redundant upper-arm roll between shoulder and elbow) has no counterpart and is dropped, so base,
# shoulder and elbow take the lineage's joints 1, 2, 4 and the wrist its joints 5, 6, 7. Other arm
# sizes have no lineage numbers (a ValueError names the option to set).
LINEAGE_ROLES = {7: (0, 1, 2, 3, 4, 5, 6), 6: (0, 1, 3, 4, 5, 6)}


def lineage_per_joint(values: tuple[float, ...], n_joints: int, what: str) -> tuple[float, ...]:
    """The lineage's 7-joint ``values`` for an arm of ``n_joints`` joints, mapped by joint role
    (see ``LINEAGE_ROLES``); 7 joints get ``values`` unchanged."""
    if len(values) != 7:
        raise ValueError(f"{what}: the lineage numbers have 7 entries, got {len(values)}")
    try:
        roles = LINEAGE_ROLES[n_joints]
    except KeyError:
        raise ValueError(f"{what}: the VICES lineage has no numbers for a {n_joints}-joint arm "
                         f"(only {', '.join(map(str, sorted(LINEAGE_ROLES)))}); pass them "
                         f"explicitly") from None
    return tuple(values[i] for i in roles)


@dataclass(frozen=True)
class ControllerProfile:
    """One complete set of controller choices (see the module docstring for each field)."""

    name: str = "custom"
    lambda_form: str = "decoupled"
    stiffness_scale: str = "linear"
    jdot: bool = False
    joint_velocity_gains: str = "lineage"
    torque_limits: str = "model"

    def __post_init__(self) -> None:
        for field, choices in (("lambda_form", LAMBDA_FORMS), ("stiffness_scale", STIFFNESS_SCALES),
                               ("joint_velocity_gains", JOINT_VELOCITY_GAINS),
                               ("torque_limits", TORQUE_LIMITS)):
            value = getattr(self, field)
            if value not in choices:
                raise ValueError(f"controller profile: unknown {field} {value!r}; "
                                 f"choose one of {', '.join(choices)}")
        if not isinstance(self.jdot, bool):
            raise ValueError(f"controller profile: jdot must be True or False, got {self.jdot!r}")

    def replace(self, **changes) -> "ControllerProfile":
        """A copy with some fields changed (named ``custom`` unless ``name`` is given)."""
        values = asdict(self)
        values["name"] = "custom"
        unknown = set(changes) - set(values)
        if unknown:
            raise ValueError(f"unknown profile field(s) {', '.join(sorted(unknown))}; "
                             f"fields: {', '.join(f.name for f in fields(self))}")
        values.update(changes)
        return ControllerProfile(**values)

    def to_dict(self) -> dict:
        return asdict(self)


PAPER = ControllerProfile(name="paper", lambda_form="decoupled", stiffness_scale="linear",
                          jdot=False, joint_velocity_gains="lineage", torque_limits="model")
VICESBOOK = ControllerProfile(name="vicesbook", lambda_form="full", stiffness_scale="log",
                              jdot=True, joint_velocity_gains="inertia", torque_limits="model")
PROFILES: dict[str, ControllerProfile] = {"paper": PAPER, "vicesbook": VICESBOOK}
DEFAULT_PROFILE = "paper"


def resolve_profile(profile: "str | ControllerProfile | dict | None") -> ControllerProfile:
    """A profile from its name (``paper``, ``vicesbook``), an instance, or a dict of fields
    (as stored in a run's config). None gives the default, ``paper``."""
    if profile is None:
        return PROFILES[DEFAULT_PROFILE]
    if isinstance(profile, ControllerProfile):
        return profile
    if isinstance(profile, dict):
        if profile.get("name") in PROFILES and PROFILES[profile["name"]].to_dict() == profile:
            return PROFILES[profile["name"]]
        try:
            return ControllerProfile(**profile)
        except TypeError as e:
            raise ValueError(f"bad controller profile {profile!r}: {e}; fields: "
                             f"{', '.join(f.name for f in fields(ControllerProfile))}") from None
    if isinstance(profile, str):
        try:
            return PROFILES[profile]
        except KeyError:
            raise ValueError(f"unknown controller profile {profile!r}; choose one of "
                             f"{', '.join(PROFILES)} or pass a ControllerProfile") from None
    raise ValueError(f"a controller profile is a name ({', '.join(PROFILES)}), a "
                     f"ControllerProfile or a dict; got {type(profile).__name__}")
