"""View-frustum culling (vicesbook.tasks.rendering): the culled render is the full render."""

from __future__ import annotations

import os

import mujoco
import numpy as np
import pytest

from vicesbook.tasks import make
from vicesbook.glstate import AGENT_RENDER_ENV, agent_render_environment
from vicesbook.tasks.rendering import (CULL_GROUP, camera_frustum, cullable, outside_frustum,
                                       update_scene_culled)
from vicesbook.tasks.wiping import scripted_policy
from vicesbook.tasks.wiping_camera import IMAGE_SIZE

def _full(task, render, physics):
    """``render(physics)`` with every geom in the scene: what the agent saw before culling."""
    task.cull_outside_view = False
    try:
        return render(physics).copy()
    finally:
        task.cull_outside_view = True


@pytest.mark.parametrize("space", ["joint_torque", "vices"])
def test_the_culled_agent_image_is_the_full_render_bit_for_bit(space):
    """Whole episodes of the wiping task: random joint torques (the arm flails, seen and unseen)
    and the scripted pressing solution (the pad sweeps the stain in view)."""
    env = make("wiping", "panda", space, seed=4, observation="image")
    task, rng = env.task, np.random.default_rng(0)
    model = env.physics.model.ptr
    link1 = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "panda/link1_collision")
    link7 = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "panda/link7_collision")
    steps, culled_link1, link7_in_view, culled_any = 0, 0, 0, set()
    for _ in range(40):  # random torques end episodes early (collisions, joint limits)
        if steps >= 100:
            break
        ts, length = env.reset(), 0
        while not ts.last() and length < 60:
            length += 1
            full = _full(task, task.render_agent_image, env.physics)
            np.testing.assert_array_equal(ts.observation["image"], full)
            np.testing.assert_array_equal(task.render_agent_image(env.physics), full)
            culled = update_scene_culled(task._renderer, model, env.physics.data.ptr,
                                         task._camera_id, task._scene_option, 1.0)
            culled_any.update(culled.tolist())
            culled_link1 += int(link1 in culled)
            link7_in_view += int(link7 not in culled)
            steps += 1
            a = (scripted_policy(env, press_depth=0.02) if space == "vices"
                 else rng.uniform(-1, 1, env.action_spec().shape))
            ts = env.step(a)
    assert steps >= 100
    # the base link (12,516 triangles) is out of view throughout; the wrist above the pressing
    # pad (a mesh, so a candidate) in view
    assert culled_link1 == steps
    if space == "vices":
        assert link7_in_view == steps
    assert model.geom_group[link1] == 0  # moved back after every scene update
    assert len(culled_any) >= 2


def test_the_culled_real_proxy_image_is_the_full_render_bit_for_bit():
    """The sim-to-real proxy's camera (moved, turned, visual meshes) culls as exactly."""
    env = make("wiping", "panda", "vices", seed=5, observation="image",
               image_pipeline="real_proxy")
    task = env.task
    env.reset()
    culled = set()
    for _ in range(25):
        task._camera_rng = np.random.default_rng(1)  # the same pixel noise for both renders
        full = _full(task, task.render_real_image, env.physics)
        task._camera_rng = np.random.default_rng(1)
        np.testing.assert_array_equal(task.render_real_image(env.physics), full)
        culled.update(update_scene_culled(task._renderer, env.physics.model.ptr,
                                          env.physics.data.ptr, task._real_camera_id,
                                          task._real_option).tolist())
        env.step(scripted_policy(env, press_depth=0.02))
    assert len(culled) >= 2  # the arm's base meshes, out of the moved camera's view


def _box_scene(half, mesh=True, camera='fovy="45"'):
    """A camera 1 m above the origin looking down, and a mocap cube: a mesh (8 vertices) or a
    box primitive."""
    corners = " ".join(f"{x * half} {y * half} {z * half}"
                       for x in (-1, 1) for y in (-1, 1) for z in (-1, 1))
    geom = ('type="mesh" mesh="cube"' if mesh else f'type="box" size="{half} {half} {half}"')
    xml = f"""<mujoco><visual><quality offsamples="0"/></visual>
      <statistic extent="1" center="0 0 0"/>
      <asset><mesh name="cube" vertex="{corners}"/></asset><worldbody>
      <light pos="0 0 3" dir="0 0 -1"/>
      <camera name="cam" pos="0 0 1" xyaxes="1 0 0 0 1 0" {camera}/>
      <body name="box" mocap="true"><geom {geom} rgba="1 0 0 1"/></body>
      </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    return model, mujoco.MjData(model)


def _renderer(model, height, width):
    """A renderer without shadows or reflections (else nothing is culled: see ``cullable``)."""
    renderer = mujoco.Renderer(model, height, width)
    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
        renderer.scene.flags[flag] = 0
    return renderer


@pytest.mark.parametrize("width,height", [(48, 48), (64, 32)])
def test_a_box_is_culled_exactly_when_it_cannot_reach_the_image(width, height):
    """A cube 0.6 m below a downward camera (fovy 45), moved out along x and y: where it is
    culled the full render is the empty view; with its corner inside it is kept, and seen."""
    half = 0.05
    model, data = _box_scene(half)
    renderer = _renderer(model, height, width)
    option = mujoco.MjvOption()
    aspect = width / height
    depth = 0.6
    data.mocap_pos[0] = [0, 0, 5.0]  # behind the camera: the empty view
    mujoco.mj_forward(model, data)
    renderer.update_scene(data, camera=0, scene_option=option)
    empty = renderer.render().copy()
    slope_y = np.tan(np.deg2rad(22.5))  # MuJoCo's fovy is the vertical field of view
    for axis, slope in ((0, slope_y * aspect), (1, slope_y)):
        # the cube's corner nearest the side plane x = s z (z the depth) lies h (1 + s) beyond
        # its centre, in x at constant depth: x_centre = s depth + gap h (1 + s)
        for gap, expect_culled in ((1.03, True), (0.97, False), (0.3, False)):
            pos = np.zeros(3)
            pos[2] = 1.0 - depth
            pos[axis] = slope * depth + gap * half * (1 + slope)
            data.mocap_pos[0] = pos
            mujoco.mj_forward(model, data)
            culled = update_scene_culled(renderer, model, data, 0, option, aspect, margin=0.0)
            seen = bool((renderer.render() != empty).any())
            renderer.update_scene(data, camera=0, scene_option=option)
            assert (culled.size == 1) == expect_culled, (axis, gap)
            if expect_culled:
                np.testing.assert_array_equal(renderer.render(), empty)
            if gap == 0.3:  # the centre out of view, an edge of the cube in it
                assert seen
    # behind the camera is out (beyond the side planes), and so is a box between the camera and
    # its near plane; one that reaches past the near plane is kept
    near = camera_frustum(renderer.scene, aspect)[4]  # 0.01 m: znear x the scene's extent of 1
    assert near == pytest.approx(0.01)
    small, small_data = _box_scene(0.1 * near)
    small_renderer = _renderer(small, height, width)
    for depth, expect in ((-0.5, 1), (0.5 * near, 1), (near, 0)):
        small_data.mocap_pos[0] = [0, 0, 1.0 - depth]
        mujoco.mj_forward(small, small_data)
        assert update_scene_culled(small_renderer, small, small_data, 0, option, aspect,
                                   margin=0.0).size == expect, depth
    small_renderer.close()
    renderer.close()
    # primitives are never culled (clipping them costs next to nothing)
    model, data = _box_scene(half, mesh=False)
    data.mocap_pos[0] = [0, 0, 5.0]
    mujoco.mj_forward(model, data)
    renderer = _renderer(model, height, width)
    assert update_scene_culled(renderer, model, data, 0, option, aspect, margin=0.0).size == 0
    renderer.close()


def test_an_off_axis_camera_culls_by_its_own_frustum():
    """A camera with intrinsics and a shifted principal point (MuJoCo's frustum_width and
    frustum_center): the cube is culled just beyond each side of its asymmetric view, never
    inside it."""
    half, depth = 0.05, 0.6
    intrinsics = ('sensorsize="0.02 0.02" focal="0.02 0.02" resolution="48 48" '
                  'principal="0.003 0"')
    model, data = _box_scene(half, camera=intrinsics)
    renderer = _renderer(model, 48, 48)
    option = mujoco.MjvOption()
    data.mocap_pos[0] = [0, 0, 5.0]
    mujoco.mj_forward(model, data)
    renderer.update_scene(data, camera=0, scene_option=option)
    empty = renderer.render().copy()
    left, right = camera_frustum(renderer.scene, 1.0)[3][:2]
    assert abs(left + right) > 0.05  # off-axis: the two side slopes differ
    for slope, side in ((right, 1.0), (left, -1.0)):
        for gap, expect_culled in ((1.03, True), (0.3, False)):
            data.mocap_pos[0] = [slope * depth + side * gap * half * (1 + abs(slope)), 0,
                                 1.0 - depth]
            mujoco.mj_forward(model, data)
            culled = update_scene_culled(renderer, model, data, 0, option, margin=0.0)
            image = renderer.render()
            assert (culled.size == 1) == expect_culled, (side, gap)
            renderer.update_scene(data, camera=0, scene_option=option)
            full = renderer.render()
            if expect_culled:
                np.testing.assert_array_equal(full, empty)
            else:
                assert (image != empty).any()
    renderer.close()


def test_the_frustum_is_the_camera_fovy():
    model, data = _box_scene(0.05)
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, IMAGE_SIZE, IMAGE_SIZE)
    renderer.update_scene(data, camera=0)
    frustum = camera_frustum(renderer.scene, 1.0)
    pos, forward, up, slopes, near = frustum
    np.testing.assert_allclose(pos, [0, 0, 1])
    np.testing.assert_allclose(forward, [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(up, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(slopes, np.tan(np.deg2rad(22.5)) * np.array([-1, 1, -1, 1]),
                               rtol=1e-6)
    # 1 m below the camera the view spans +-0.414 m: a 2 cm cube at 0.45 m is out, and so is one
    # behind the camera; at 0.4285 m one is out (its corner 0.14 mm beyond the plane), but turned
    # by 45 degrees about the view axis its corner reaches in
    eye = np.repeat(np.eye(3)[None], 4, axis=0)
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    eye[3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    centers = np.array([[0, 0, 0.0], [0.45, 0, 0.0], [0, 0, 2.0], [0.4285, 0, 0.0]])
    out = outside_frustum(centers, eye, np.full((4, 3), 0.01), frustum)
    assert out.tolist() == [False, True, True, False]
    assert outside_frustum(centers[3:], eye[:1], np.full((1, 3), 0.01), frustum).tolist() == [True]
    renderer.close()


def test_an_option_that_shows_the_cull_group_is_refused():
    model, data = _box_scene(0.05)
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, 16, 16)
    option = mujoco.MjvOption()
    option.geomgroup[CULL_GROUP] = 1
    with pytest.raises(ValueError, match=f"geom group {CULL_GROUP}"):
        update_scene_culled(renderer, model, data, 0, option, 1.0)
    renderer.close()


_RENDER_FRAMES = """
import hashlib, os
from vicesbook.tasks import make
from vicesbook.tasks.wiping import scripted_policy
from vicesbook.rl.workers import parent_holds_render_state
env = make("wiping", "panda", "vices", seed=2, observation="image")
ts, digest = env.reset(), hashlib.sha256()
for _ in range(30):
    digest.update(ts.observation["image"].tobytes())
    ts = env.step(scripted_policy(env, press_depth=0.02))
threads = [open(f"/proc/self/task/{t}/comm").read() for t in os.listdir("/proc/self/task")]
print(digest.hexdigest(), parent_holds_render_state(),
      any(t.startswith("llvmpipe") for t in threads))
"""


def test_rasterising_in_the_rendering_thread_gives_the_same_images():
    """LP_NUM_THREADS=0 (agent_render_environment) against llvmpipe's 2 rasteriser threads: the
    same 30 frames of a pressing episode, bit for bit."""
    import subprocess
    import sys
    out = {}
    for threads in ("0", "2"):
        env = {**os.environ, "LP_NUM_THREADS": threads, "MUJOCO_GL": "egl"}
        run = subprocess.run([sys.executable, "-c", _RENDER_FRAMES], env=env, check=True,
                             capture_output=True, text=True)
        out[threads] = run.stdout.split()
    assert out["0"][0] == out["2"][0]
    assert out["0"][2] == "False" and out["2"][2] == "True"  # llvmpipe threads only with 2
    # without driver threads to see, the opened context still keeps worker processes from forking
    assert out["0"][1] == out["2"][1] == "True"


def test_the_agent_render_environment_keeps_what_the_user_set():
    assert agent_render_environment({"A": "1"}) == {"A": "1", **AGENT_RENDER_ENV}
    assert agent_render_environment({"LP_NUM_THREADS": "3"})["LP_NUM_THREADS"] == "3"
    assert AGENT_RENDER_ENV == {"LP_NUM_THREADS": "0"}


def test_campaign_items_start_with_the_agent_render_environment(tmp_path, monkeypatch):
    import sys
    import time

    from vicesbook.campaign.execute import _run_subprocess
    cmd = [sys.executable, "-c", "import os; print('LP=' + os.environ['LP_NUM_THREADS'])"]
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    code, _ = _run_subprocess(cmd, str(tmp_path / "a.log"), time.time() + 60)
    assert code == 0 and "LP=0" in (tmp_path / "a.log").read_text()
    monkeypatch.setenv("LP_NUM_THREADS", "3")
    _run_subprocess(cmd, str(tmp_path / "b.log"), time.time() + 60)
    assert "LP=3" in (tmp_path / "b.log").read_text()


def test_a_reset_renders_the_agent_image_once(monkeypatch):
    """The image observable declares its spec (48x48x3 uint8), so composer takes no extra render
    at every reset to learn its shape."""
    from vicesbook.tasks import wiping
    calls = []
    render = wiping.SurfaceWiping.render_agent_image
    monkeypatch.setattr(wiping.SurfaceWiping, "render_agent_image",
                        lambda self, physics: calls.append(1) or render(self, physics))
    env = make("wiping", "panda", "vices", seed=0, observation="image")
    env.reset()
    calls.clear()
    ts = env.reset()
    assert len(calls) == 1
    spec = env.observation_spec()["image"]
    assert spec.shape == (IMAGE_SIZE, IMAGE_SIZE, 3) and spec.dtype == np.uint8
    assert ts.observation["image"].shape == spec.shape and ts.observation["image"].dtype == np.uint8
    calls.clear()
    env.step(np.zeros(env.action_spec().shape))
    assert len(calls) == 1


def test_nothing_is_culled_where_the_frustum_does_not_decide_the_image():
    """Shadows, reflections, stereo or a segmentation render: an off-screen mesh can matter."""
    model, data = _box_scene(0.05)
    data.mocap_pos[0] = [0, 0, 5.0]  # behind the camera
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, 16, 16)
    option = mujoco.MjvOption()
    renderer.update_scene(data, camera=0, scene_option=option)
    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
        renderer.scene.flags[flag] = 0
    assert cullable(renderer)
    assert update_scene_culled(renderer, model, data, 0, option).size == 1
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 1
    assert not cullable(renderer)
    assert update_scene_culled(renderer, model, data, 0, option).size == 0
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    renderer.scene.stereo = mujoco.mjtStereo.mjSTEREO_SIDEBYSIDE
    assert update_scene_culled(renderer, model, data, 0, option).size == 0
    renderer.scene.stereo = mujoco.mjtStereo.mjSTEREO_NONE
    renderer.enable_segmentation_rendering()
    assert update_scene_culled(renderer, model, data, 0, option).size == 0
    renderer.close()
