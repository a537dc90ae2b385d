"""The wiping task's camera: the agent's 48 x 48 image, and the sim-to-real image pipeline.

:class:`WipingCamera` is mixed into :class:`~vicesbook.tasks.wiping.SurfaceWiping`: it renders
the agent's view (``image_pipeline="sim"``) or the paper's sim-to-real composite
(``image_pipeline="real_proxy"``, section V-C): a "real" camera image, the stain segmented from
it by colour, painted onto a clean render of the same state. The task provides the renderer
state it reads (``_renderer``, ``_camera_id``, ``_real_camera_id``, ``_top``, ``_elements``,
``cull_outside_view``; see ``SurfaceWiping.after_compile``).
"""

from __future__ import annotations

import mujoco
import numpy as np
from dm_control.composer.observation import observable
from dm_env import specs

from vicesbook.glstate import note_context
from vicesbook.tasks.rendering import update_scene_culled

IMAGE_SIZE = 48  # px
# The paper's sim-to-real image pipeline (section V-C), ``image_pipeline="real_proxy"``: a "real"
# camera image, rendered at REAL_IMAGE_SIZE with the visual meshes (not the collision geoms), a warmer and
# brighter light, a whiteboard-white table, a darker marker-blue stain and pixel noise, from a
# camera REAL_CAMERA_SHIFT away from the agent's and turned by REAL_CAMERA_TURN; the stain is
# segmented by colour (blue dominance: b >= SEGMENT_MIN_BLUE and b - max(r, g) >=
# SEGMENT_MARGIN, in [0, 1]), the mask (reduced to 48 x 48 by block majority if REAL_IMAGE_SIZE were larger) is
# painted in STAIN_PIXEL onto a clean agent render (no stain) of the
# same state: that composite is the agent's image.
IMAGE_PIPELINES = ("sim", "real_proxy")
REAL_IMAGE_SIZE = IMAGE_SIZE  # px (the agent renderer's: one GL context)
REAL_CAMERA_SHIFT = (0.006, -0.004, 0.010)  # m, table frame
REAL_CAMERA_TURN = np.deg2rad(1.0)  # rad about the vertical, plus a ~0.6 degree tilt
REAL_LIGHT_GAIN = (1.15, 1.05, 0.85)  # RGB gain of every light's diffuse colour
REAL_TABLE_RGBA = (0.96, 0.96, 0.93, 1.0)  # a whiteboard
REAL_STAIN_RGB = (0.05, 0.20, 0.60)  # a marker
REAL_PIXEL_NOISE = 4.0  # std of the camera's pixel noise, in 0-255 units
SEGMENT_MIN_BLUE = 0.25
SEGMENT_MARGIN = 0.12
STAIN_PIXEL = (83, 159, 255)  # uint8 RGB painted where the stain is segmented: the sim render of a stain disc



class WipingCamera:
    """The wiping task's renders (a mixin of :class:`~vicesbook.tasks.wiping.SurfaceWiping`)."""

    def _update_scene(self, renderer, physics, camera_id: int, option) -> None:
        if self.cull_outside_view:
            update_scene_culled(renderer, physics.model.ptr, physics.data.ptr, camera_id, option)
        else:
            renderer.update_scene(physics.data.ptr, camera=camera_id, scene_option=option)

    def render_agent_image(self, physics) -> np.ndarray:
        """The agent's 48x48 RGB view (cheap settings: collision geoms only, no shadows,
        reflections or skybox; MuJoCo's own renderer, ~20 % faster than dm_control's here;
        the geoms outside the view culled, see :mod:`vicesbook.tasks.rendering`)."""
        if self._renderer is None:
            note_context()
            self._renderer = mujoco.Renderer(physics.model.ptr, IMAGE_SIZE, IMAGE_SIZE)
            self._scene_option = mujoco.MjvOption()
            self._scene_option.geomgroup[:] = 0
            self._scene_option.geomgroup[0] = 1
        r = self._renderer
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX):
            r.scene.flags[flag] = 0
        # the geoms outside the view left out: the same image, faster
        self._update_scene(r, physics, self._camera_id, self._scene_option)
        return r.render()

    # --- the sim-to-real image pipeline (image_pipeline="real_proxy") ---------------------------
    def render_real_image(self, physics) -> np.ndarray:
        """The "real" camera's REAL_IMAGE_SIZE^2 RGB image: the visual meshes, other
        lighting and colours, a moved camera, pixel noise. Restores the model's colours and
        lights (rendering never touches the physics)."""
        model = physics.model.ptr
        if self._real_renderer is None:
            # the agent's renderer (one GL context: switching between two contexts on every
            # observation cost ~1 s a frame with EGL on a software rasteriser)
            if self._renderer is None:
                self.render_agent_image(physics)
            self._real_renderer = self._renderer
            self._real_option = mujoco.MjvOption()
            self._real_option.geomgroup[:] = 0
            self._real_option.geomgroup[:3] = 1
        top_id = int(self._top.element_id)
        element_ids = np.asarray(self._elements.element_id)
        saved = (model.light_diffuse.copy(), model.geom_rgba[top_id].copy(),
                 model.geom_rgba[element_ids].copy())
        try:
            model.light_diffuse[:] = np.clip(saved[0] * np.array(REAL_LIGHT_GAIN), 0, 1)
            model.geom_rgba[top_id] = REAL_TABLE_RGBA
            model.geom_rgba[element_ids, :3] = REAL_STAIN_RGB
            r = self._real_renderer
            # the meshes instead of the collision geoms; no shadows (they cost 7 x the render)
            for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
                r.scene.flags[flag] = 0
            self._update_scene(r, physics, self._real_camera_id, self._real_option)
            image = r.render().astype(np.float64)
        finally:
            model.light_diffuse[:] = saved[0]
            model.geom_rgba[top_id] = saved[1]
            model.geom_rgba[element_ids] = saved[2]
        rng = getattr(self, "_camera_rng", None) or np.random.default_rng(0)
        image += rng.normal(0.0, REAL_PIXEL_NOISE, image.shape)
        return np.clip(np.rint(image), 0, 255).astype(np.uint8)

    def render_clean_image(self, physics) -> np.ndarray:
        """The agent's 48x48 render of the current state without the stain."""
        model = physics.model.ptr
        element_ids = np.asarray(self._elements.element_id)
        saved = model.geom_rgba[element_ids, 3].copy()
        try:
            model.geom_rgba[element_ids, 3] = 0.0
            return self.render_agent_image(physics)
        finally:
            model.geom_rgba[element_ids, 3] = saved

    def render_pipeline_image(self, physics) -> np.ndarray:
        """The composite the agent sees with ``image_pipeline="real_proxy"``; the parts are in
        ``last_pipeline`` (``real``, ``mask``, ``clean``, ``composite``)."""
        real = self.render_real_image(physics)
        mask = downsample_mask(segment_stain(real), IMAGE_SIZE)
        clean = self.render_clean_image(physics)
        composite = superimpose(clean, mask)
        self.last_pipeline = {"real": real, "mask": mask, "clean": clean,
                              "composite": composite}
        return composite

    def close_renderers(self) -> None:
        renderer = getattr(self, "_renderer", None)
        if renderer is not None:
            renderer.close()
        self._renderer = self._real_renderer = None


class _AgentImage(observable.Generic):
    """The agent's IMAGE_SIZE^2 RGB observable, with its array spec."""

    @property
    def array_spec(self):
        return specs.Array((IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8)


def segment_stain(image: np.ndarray) -> np.ndarray:
    """Colour segmentation of the marker stain in an RGB uint8 image: a boolean mask of the
    pixels whose blue is at least SEGMENT_MIN_BLUE and exceeds both red and green by
    SEGMENT_MARGIN (in [0, 1] units)."""
    rgb = image.astype(np.float64) / 255.0
    blue = rgb[..., 2]
    return (blue >= SEGMENT_MIN_BLUE) & (blue - np.maximum(rgb[..., 0], rgb[..., 1])
                                         >= SEGMENT_MARGIN)


def downsample_mask(mask: np.ndarray, size: int) -> np.ndarray:
    """A square mask reduced to size x size by block majority (>= half of a block)."""
    f = mask.shape[0] // size
    blocks = mask[:size * f, :size * f].reshape(size, f, size, f)
    return blocks.mean(axis=(1, 3)) >= 0.5


def superimpose(clean: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The clean render with STAIN_PIXEL painted where ``mask`` is set."""
    out = clean.copy()
    out[mask] = STAIN_PIXEL
    return out
