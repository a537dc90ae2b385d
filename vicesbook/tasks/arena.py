"""The arena every task builds on: floor, light, pedestal, overview camera and physics options."""

from __future__ import annotations

from dm_control import composer

from vicesbook.robots.arm import INTEGRATOR, PHYSICS_TIMESTEP

BASE_POS = (0.0, 0.0, 0.9)  # m: the arm's base on a 0.9 m pedestal above the floor


class Arena(composer.Arena):
    """Floor, lights, and physics options (2 ms, implicitfast, pyramidal cones, no noslip)."""

    def _build(self, name: str = "arena") -> None:
        super()._build(name=name)
        root = self.mjcf_model
        root.option.timestep = PHYSICS_TIMESTEP
        root.option.integrator = INTEGRATOR
        root.option.noslip_iterations = 0
        root.option.cone = "pyramidal"
        root.visual.quality.shadowsize = 2048
        # 16 slices / 4 stacks for cylinders and spheres (MuJoCo's 28 / 16 cost 3x the render
        # time of a 48x48 agent image on a software rasteriser; videos still look round)
        root.visual.quality.numslices = 16
        root.visual.quality.numstacks = 4
        root.visual.__getattr__("global").offwidth = 1280
        root.visual.__getattr__("global").offheight = 720
        root.asset.add("texture", name="grid", type="2d", builtin="checker", width=256,
                       height=256, rgb1=[0.82, 0.84, 0.86], rgb2=[0.74, 0.76, 0.78])
        root.asset.add("material", name="grid", texture="grid", texrepeat=[8, 8], reflectance=0)
        root.worldbody.add("geom", name="floor", type="plane", size=[3, 3, 0.1],
                           material="grid", contype=0, conaffinity=0, group=1)
        root.worldbody.add("light", name="top", pos=[0.5, 0, 3], dir=[0, 0, -1],
                           diffuse=[0.6, 0.6, 0.6], castshadow=True)
        root.worldbody.add("geom", name="pedestal", type="cylinder", size=[0.12, BASE_POS[2] / 2],
                           pos=[BASE_POS[0], BASE_POS[1], BASE_POS[2] / 2],
                           rgba=[0.3, 0.3, 0.35, 1], contype=0, conaffinity=0, group=1)
        # looks at the workspace in front of the arm (0.4, 0.05, 1.0) from the front right
        root.worldbody.add("camera", name="overview", pos=[1.25, -0.85, 1.55],
                           xyaxes=[0.727, 0.687, 0, -0.279, 0.295, 0.914], fovy=45)
