"""Tools that mount on an arm's flange, built from primitive geoms (fast, exact collision).

Each tool is a composer ``Entity`` whose MJCF has a ``tcp`` site: the tool centre point that the
end-effector controllers regulate. Frames: the tool's z axis continues the flange's z axis
(pointing out of the flange); the tcp sits on that axis.
"""

from __future__ import annotations

from dm_control import composer, mjcf


class Tool(composer.Entity):
    """Base class: a rigid tool with a ``tcp`` site and named collision geoms."""

    def _build(self, name: str) -> None:
        self._mjcf_root = mjcf.RootElement(model=name)
        self._body = self._mjcf_root.worldbody.add("body", name="tool")
        self._make(self._body)
        self._tcp = self._mjcf_root.find("site", "tcp")

    def _make(self, body) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def mjcf_model(self):
        return self._mjcf_root

    @property
    def tcp_site(self):
        """The tool centre point site."""
        return self._tcp

    @property
    def collision_geoms(self) -> list:
        return [g for g in self._mjcf_root.find_all("geom") if g.contype != 0 or g.conaffinity != 0]


class ClosedGripper(Tool):
    """A parallel gripper frozen closed, leaving a gap between the fingers that cages a bar handle.

    The fingers face each other along the tool's x axis (gap ``gap``, default 0.04 m, for a bar
    of diameter up to ~0.03 m) and are 0.06 m wide along y and 0.06 m long along z, so a
    vertical bar between them is caged along x and held within +-0.03 m along y, and can turn
    about its own axis inside the cage, as in the paper's door task. Masses: palm 0.6 kg, fingers
    2 x 0.05 kg (Franka's hand: 0.73 kg).
    """

    def _build(self, name: str = "closed_gripper", gap: float = 0.04) -> None:
        self._gap = gap
        super()._build(name)

    def _make(self, body) -> None:
        half_gap = self._gap / 2
        body.add("geom", name="palm", type="box", size=[0.035, 0.04, 0.01], pos=[0, 0, 0.01],
                 mass=0.6, rgba=[0.2, 0.2, 0.2, 1])
        for side, sign in (("front", 1.0), ("back", -1.0)):
            body.add("geom", name=f"{side}_finger", type="box", size=[0.006, 0.03, 0.03],
                     pos=[sign * (half_gap + 0.006), 0, 0.05], mass=0.05, rgba=[0.7, 0.7, 0.7, 1],
                     friction=[0.3, 0.005, 0.0001])
        # tcp: centre of the cage, between the finger midpoints.
        body.add("site", name="tcp", pos=[0, 0, 0.05], size=[0.005], rgba=[1, 0, 0, 1], group=3)

    @property
    def gap(self) -> float:
        return self._gap


# The wiping pad's contact parameters. The pad has contact priority PAD_PRIORITY, above the
# wiping table's (1), so that MuJoCo uses the pad's solref, solimp and friction for every
# pad-table contact (the task sets the pad's friction to the episode's sampled table friction).
PAD_PRIORITY = 2
PAD_STIFFNESS = 4000.0  # N/m over the whole face: 25 N (the paper's ~28 N mean) squeezes ~6 mm
PAD_IMPEDANCE = 0.9  # MuJoCo impedance d, flat over the squeeze: the force is linear in it
PAD_SOLIMP = (PAD_IMPEDANCE, PAD_IMPEDANCE, 0.01, 0.5, 2.0)
PAD_DAMPRATIO = 1.0  # critically damped: no bounce
PAD_FACE_CONTACTS = 4  # MuJoCo's box-box collision: one contact per corner of a flat face
PAD_HALF_SIZE = (0.04, 0.04, 0.01)  # m


def pad_solref(invweight: float, stiffness: float = PAD_STIFFNESS,
               n_contacts: int = PAD_FACE_CONTACTS) -> tuple[float, float]:
    """The pad's ``solref = (timeconst, dampratio)`` that makes its face a spring of
    ``stiffness`` N/m on a model where the pad's body has translational ``invweight`` (MuJoCo's
    ``body_invweight0``, 1/kg), elliptic friction cones.

    MuJoCo's soft contact (documentation, "Solver parameters"; ``engine_core_constraint.c``): each
    contact row has the reference acceleration ``a_ref = -b v - k d r`` with ``k = 1 / (d_max^2
    timeconst^2 dampratio^2)`` and the regulariser ``R = (1 - d) / d * invweight``; at rest the
    row's force is ``k d r / R``. With ``n_contacts`` rows sharing a load W at squeeze r,
    ``W = n k d^2 r / ((1 - d) invweight)``, so ``stiffness = n k d^2 / ((1 - d) invweight)``.
    The regulariser uses the body's inverse weight, not its mass, so the same softness needs a
    different ``timeconst`` on each arm (the task sets it after compiling).
    """
    d = PAD_IMPEDANCE
    k = stiffness * (1.0 - d) * invweight / (n_contacts * d * d)
    timeconst = 1.0 / (d * PAD_DAMPRATIO * k ** 0.5)
    return timeconst, PAD_DAMPRATIO


class WipingTool(Tool):
    """A flat, soft wiping pad (a whiteboard eraser): a rigid 0.04 m stem and a soft box pad.

    The pad governs its contact with the table (``priority`` PAD_PRIORITY above the table's):
    flat impedance ``PAD_SOLIMP`` and a ``solref`` from :func:`pad_solref`, so that the face
    squeezes like a spring of ``PAD_STIFFNESS`` = 4000 N/m (6 mm at 25 N), critically damped: the
    paper's "soft material that creates contact forces that increase proportionally to the
    penetration". The task recomputes the solref for the compiled arm (its ``body_invweight0``);
    the default here is for a 13 kg effective mass (the Panda's 0.075 1/kg).
    ``tests/test_task_fidelity.py`` checks the settled squeeze of a pad pressed with a known
    force against this model. The wiping scene uses elliptic friction cones: with pyramidal
    cones MuJoCo scales the rows' regulariser by mu^2 (1 + mu^2) / 2, which would make the pad
    200 times stiffer on a mu = 0.1 table than on a mu = 1 one. Previously the table governed the
    contact (0.001 m impedance width): the pad touched in ~4 of 25 substeps with 150-200 N peaks,
    bouncing instead of pressing. Pad 0.08 x 0.08 x 0.02 m; mass 0.3 kg in all.
    """

    def _build(self, name: str = "wiping_tool") -> None:
        super()._build(name)

    def _make(self, body) -> None:
        body.add("geom", name="stem", type="cylinder", size=[0.015, 0.02], pos=[0, 0, 0.02],
                 mass=0.15, rgba=[0.3, 0.3, 0.3, 1])
        body.add("geom", name="pad", type="box", size=list(PAD_HALF_SIZE), pos=[0, 0, 0.05],
                 mass=0.15, rgba=[0.9, 0.9, 0.2, 1], priority=PAD_PRIORITY,
                 solref=list(pad_solref(0.075)), solimp=list(PAD_SOLIMP),
                 friction=[1.0, 0.005, 0.0001])
        # tcp: centre of the pad's contact face.
        body.add("site", name="tcp", pos=[0, 0, 0.06], size=[0.005], rgba=[1, 0, 0, 1], group=3)


TOOLS = {"closed_gripper": ClosedGripper, "wiping_tool": WipingTool}


def make_tool(name: str) -> Tool:
    try:
        return TOOLS[name]()
    except KeyError:
        raise ValueError(f"unknown tool {name!r}; choose one of {', '.join(TOOLS)}") from None
