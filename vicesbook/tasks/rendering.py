"""View-frustum culling for the agent's camera: the same image, fewer triangles.

MuJoCo hands every visible geom of the scene to OpenGL, in view or not, and on a software
rasteriser (EGL on llvmpipe, the only renderer of a CPU machine) each costs its draw call and its
vertices. In the wiping task's top view the Panda's base link (``link1_collision``, 12,516
triangles) is never in view and cost half of the 48x48 render (1.02 -> 0.55 ms a frame,
``tests/benchmarks/bench_render.py``).

``update_scene_culled`` leaves out of the scene every mesh geom whose bounding box
(``geom_aabb``, in the geom's frame, posed by ``geom_xpos`` / ``geom_xmat``) lies entirely outside
one of the four side planes of the camera's frustum, or entirely nearer than its near plane, by a
margin. Such a geom cannot cover a pixel, so the rendered image is the same, bit for bit
(``tests/test_rendering.py`` compares culled and full renders over whole episodes). The frustum
is MuJoCo's own: the scene camera's ``frustum_*`` fields, with the half-width MuJoCo's renderer
derives from the viewport's aspect ratio. Planes and height fields (``geom_rbound`` = 0,
unbounded) are never culled, nor is anything in an orthographic view, a stereo view, a scene
with shadows or reflections (an off-screen geom can cast one into view) or a segmentation
render (``cullable``). Only meshes are culled: an
off-screen primitive is clipped at next to no cost (culling the Sawyer's 9 off-screen primitive
collision geoms saved nothing measurable and cost the second scene update). The test is compiled
with numba (~30 us a frame, both scene updates included; ~15 us when nothing is culled).

``LP_NUM_THREADS=0`` for the processes that render agent images: see :mod:`vicesbook.glstate`.
"""

from __future__ import annotations

import mujoco
import numpy as np

from vicesbook.control.kernels import cached_njit

CULL_GROUP = mujoco.mjNGROUP - 1  # where a culled geom is moved while the scene is built
CULL_MARGIN = 0.01  # m: how far outside a plane a box must be
MESH = int(mujoco.mjtGeom.mjGEOM_MESH)  # only meshes are culled (see the module note)


def camera_frustum(scene: mujoco.MjvScene, aspect: float):
    """The scene camera's frame and frustum: ``(pos, forward, up, slopes, near)``, ``slopes =
    (left, right, bottom, top)`` the side planes as x/z and y/z slopes in camera coordinates
    (x = forward x up, y up, z forward), or None for an orthographic camera."""
    cam = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])
    if cam.orthographic:
        return None
    near = float(cam.frustum_near)
    half_width = cam.frustum_width or 0.5 * aspect * (cam.frustum_top - cam.frustum_bottom)
    slopes = np.array([cam.frustum_center - half_width, cam.frustum_center + half_width,
                       cam.frustum_bottom, cam.frustum_top]) / near
    return (np.asarray(cam.pos, float), np.asarray(cam.forward, float),
            np.asarray(cam.up, float), slopes, near)


@cached_njit
def _planes(forward, up, slopes, pos, near):
    """The frustum's 4 side planes and its near plane in world coordinates: outward unit normals
    (5, 3) and offsets (5,), a point p being outside plane j where normals[j] . p > offsets[j]."""
    f = forward / np.sqrt(forward @ forward)
    u = up - f * (up @ f)
    u = u / np.sqrt(u @ u)
    r = np.array([f[1] * u[2] - f[2] * u[1], f[2] * u[0] - f[0] * u[2],
                  f[0] * u[1] - f[1] * u[0]])
    normals = np.empty((5, 3))
    # camera coordinates: the side planes x = s z and y = s z pass through the camera
    normals[0] = -r + slopes[0] * f
    normals[1] = r - slopes[1] * f
    normals[2] = -u + slopes[2] * f
    normals[3] = u - slopes[3] * f
    normals[4] = -f
    offsets = np.empty(5)
    for j in range(5):
        normals[j] /= np.sqrt(normals[j] @ normals[j])
        offsets[j] = normals[j] @ pos
    offsets[4] -= near  # -f . (p - pos) > -near: nearer than the near plane
    return normals, offsets


@cached_njit
def _outside_boxes(centers, axes, half_sizes, normals, offsets, margin, out):
    """out[i] = box i (centre, axes (3, 3) as columns, half sizes) lies beyond one plane by more
    than ``margin``."""
    for i in range(centers.shape[0]):
        out[i] = False
        for j in range(normals.shape[0]):
            n = normals[j]
            extent = 0.0  # the box's support along n
            for k in range(3):
                extent += abs(n[0] * axes[i, 0, k] + n[1] * axes[i, 1, k]
                              + n[2] * axes[i, 2, k]) * half_sizes[i, k]
            if n @ centers[i] - offsets[j] - extent > margin:
                out[i] = True
                break


@cached_njit
def _culled_geoms(xpos, xmat, aabb, rbound, gtype, group, shown, normals, offsets, margin, out):
    """Fill ``out`` with the ids of the shown meshes whose posed bounding box lies outside the
    frustum; returns their number."""
    count = 0
    center = np.empty((1, 3))
    axes = np.empty((1, 3, 3))
    flag = np.empty(1, np.bool_)
    for g in range(xpos.shape[0]):
        if gtype[g] != MESH or rbound[g] <= 0.0 or group[g] < 0 or group[g] >= shown.shape[0] \
                or not shown[group[g]]:
            continue
        for a in range(3):
            for b in range(3):
                axes[0, a, b] = xmat[g, 3 * a + b]
        for a in range(3):
            center[0, a] = xpos[g, a] + axes[0, a, 0] * aabb[g, 0] + axes[0, a, 1] * aabb[g, 1] \
                + axes[0, a, 2] * aabb[g, 2]
        _outside_boxes(center, axes, aabb[g:g + 1, 3:], normals, offsets, margin, flag)
        if flag[0]:
            out[count] = g
            count += 1
    return count


def outside_frustum(centers: np.ndarray, axes: np.ndarray, half_sizes: np.ndarray, frustum,
                    margin: float = 0.0) -> np.ndarray:
    """Which boxes lie entirely outside the frustum of ``camera_frustum`` (beyond one of its four
    side planes, or nearer than its near plane) by more than ``margin`` (m).

    ``centers`` (n, 3) m, world; ``axes`` (n, 3, 3): each box's axes as columns, in world
    coordinates (a geom's ``xmat``); ``half_sizes`` (n, 3) m."""
    pos, forward, up, slopes, near = frustum
    normals, offsets = _planes(forward, up, slopes, pos, near)
    out = np.zeros(len(centers), bool)
    _outside_boxes(np.ascontiguousarray(centers, float), np.ascontiguousarray(axes, float),
                   np.ascontiguousarray(half_sizes, float), normals, offsets, float(margin), out)
    return out


def cullable(renderer: mujoco.Renderer) -> bool:
    """Whether what ``renderer`` draws from its scene is decided by the mono camera's frustum
    alone: no stereo (each eye has its own frustum), no extra scene transform, no shadows or
    reflections (an off-screen geom can cast one into view), no segmentation image (its colours
    are scene indices)."""
    scene = renderer.scene
    flags = scene.flags
    return (scene.stereo == mujoco.mjtStereo.mjSTEREO_NONE and not scene.enabletransform
            and not flags[mujoco.mjtRndFlag.mjRND_SHADOW]
            and not flags[mujoco.mjtRndFlag.mjRND_REFLECTION]
            and not flags[mujoco.mjtRndFlag.mjRND_SEGMENT]
            and not getattr(renderer, "_segmentation_rendering", False))


def update_scene_culled(renderer: mujoco.Renderer, model: mujoco.MjModel, data: mujoco.MjData,
                        camera: int, option: mujoco.MjvOption, aspect: float | None = None,
                        margin: float = CULL_MARGIN) -> np.ndarray:
    """``renderer.update_scene(data, camera, option)`` without the geoms outside the camera's
    view; returns the ids of the geoms left out. ``aspect``: the image's width / height
    (default: the renderer's). Nothing is culled unless :func:`cullable` (set the scene's shadow
    and reflection flags off before calling).

    The culled geoms are moved to ``CULL_GROUP`` while the scene is built and moved back before
    this returns (the geom group plays no part in the physics); ``option`` must hide that group.
    """
    shown = np.asarray(option.geomgroup, bool)
    if shown[CULL_GROUP]:
        raise ValueError(f"the scene option shows geom group {CULL_GROUP}, the group culled geoms "
                         f"are hidden in; hide it (option.geomgroup[{CULL_GROUP}] = 0)")
    renderer.update_scene(data, camera=camera, scene_option=option)
    if not cullable(renderer):
        return np.zeros(0, int)
    frustum = camera_frustum(renderer.scene, aspect if aspect is not None
                             else renderer.width / renderer.height)
    if frustum is None:
        return np.zeros(0, int)
    pos, forward, up, slopes, near = frustum
    normals, offsets = _planes(forward, up, slopes, pos, near)
    out = np.empty(model.ngeom, np.int64)
    count = _culled_geoms(data.geom_xpos, data.geom_xmat, model.geom_aabb, model.geom_rbound,
                          model.geom_type, model.geom_group, shown, normals, offsets,
                          float(margin), out)
    culled = out[:count]
    if count:
        saved = model.geom_group[culled].copy()
        try:
            model.geom_group[culled] = CULL_GROUP
            renderer.update_scene(data, camera=camera, scene_option=option)
        finally:
            model.geom_group[culled] = saved
    return culled

