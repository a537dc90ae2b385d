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


class WipingTool(Tool):
    """A flat, soft wiping pad (a whiteboard eraser): a rigid 0.04 m stem and a soft box pad.

    The pad's contact is soft: ``solref = (timeconst, dampratio) = (0.02 s, 1)`` and
    ``solimp = (0.9, 0.95, 0.002 m)`` make the normal force grow with penetration like a stiff
    sponge (MuJoCo's reference acceleration a = -b v - k x, k = 1 / (d_width^2 timeconst^2
    dampratio^2), see the MuJoCo documentation, section "Solver parameters"). Pad 0.08 x 0.08 x
    0.02 m; mass 0.3 kg in all.
    """

    def _build(self, name: str = "wiping_tool") -> None:
        super()._build(name)

    def _make(self, body) -> None:
        body.add("geom", name="stem", type="cylinder", size=[0.015, 0.02], pos=[0, 0, 0.02],
                 mass=0.15, rgba=[0.3, 0.3, 0.3, 1])
        body.add("geom", name="pad", type="box", size=[0.04, 0.04, 0.01], pos=[0, 0, 0.05],
                 mass=0.15, rgba=[0.9, 0.9, 0.2, 1], solref=[0.02, 1.0],
                 solimp=[0.9, 0.95, 0.002, 0.5, 2], friction=[1.0, 0.005, 0.0001])
        # tcp: centre of the pad's contact face.
        body.add("site", name="tcp", pos=[0, 0, 0.06], size=[0.005], rgba=[1, 0, 0, 1], group=3)


TOOLS = {"closed_gripper": ClosedGripper, "wiping_tool": WipingTool}


def make_tool(name: str) -> Tool:
    try:
        return TOOLS[name]()
    except KeyError:
        raise ValueError(f"unknown tool {name!r}; choose one of {', '.join(TOOLS)}") from None
