"""Worker processes: image tasks train with workers (no fork-after-render hang), every task
trains over 2 workers, failures are reported instead of hanging.

Each training here runs in a child process under a wall-clock timeout, so that a hang fails the
test instead of stalling the suite (the wiping image task with 2 workers once sat in futex
waits for 500 s).
"""

import inspect
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from vicesbook.rl.workers import EnvSpec, VecEnv, choose_start_method

ROOT = Path(__file__).resolve().parents[1]
TINY = {"rollout_steps": 8, "num_envs": 2, "minibatches": 2, "epochs": 1}
TIMEOUT = 300  # s; 2 iterations of wiping (image) over 2 workers take ~10 s on a 2-core machine


def _tasks_take_profile() -> bool:
    """Whether the tasks accept ``profile=`` yet (it lands with the controller-fidelity work);
    checked on the signatures, without building (and rendering) anything here."""
    from vicesbook.tasks.door import DoorOpening
    from vicesbook.tasks.path_following import PathFollowing
    from vicesbook.tasks.wiping import SurfaceWiping
    return all("profile" in inspect.signature(c.__init__).parameters
               for c in (PathFollowing, DoorOpening, SurfaceWiping))


needs_profile = pytest.mark.skipif(not _tasks_take_profile(),
                                   reason="tasks.make does not take profile= yet")


def _run_script(body: str, tmp_path: Path, timeout: float = TIMEOUT) -> tuple[str, float]:
    script = tmp_path / "job.py"
    script.write_text("import os\nos.environ.setdefault('MUJOCO_GL', 'egl')\n\n\ndef main():\n"
                      + textwrap.indent(textwrap.dedent(body), "    ")
                      + "\n\nif __name__ == '__main__':\n    main()\n")
    start = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True,
                              text=True, timeout=timeout, env={**os.environ, "MUJOCO_GL": "egl"})
    except subprocess.TimeoutExpired:
        pytest.fail(f"training hung: no result within {timeout} s")
    took = time.perf_counter() - start
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout, took


@needs_profile
@pytest.mark.parametrize("workers", [2, None], ids=["two_workers", "default_layout"])
def test_image_task_trains_two_iterations_with_workers(tmp_path, workers):
    # None: this machine's default layout; with 2+ cores the learner renders its own group
    # after the workers were forked
    out, took = _run_script(f"""
        from vicesbook.experiments.train import train
        table = train(task="wiping", workers={workers!r}, steps=32, out={str(tmp_path / 'w')!r},
                      ppo_options={TINY!r}, show_progress=False)
        print("ITERATIONS", len(table))
    """, tmp_path)
    assert "ITERATIONS 2" in out
    print(f"wiping (image), workers={workers}, 2 iterations: {took:.1f} s")


def test_image_env_over_two_workers_after_the_parent_rendered(tmp_path):
    # a parent that already holds a renderer (a notebook that showed a video) would hang forked
    # workers: the start method falls back to forkserver by itself
    out, _ = _run_script("""
        import mujoco
        from vicesbook.rl.ppo import PPO, PPOConfig
        from vicesbook.rl.workers import EnvSpec, VecEnv
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
        renderer = mujoco.Renderer(model, 48, 48)
        renderer.update_scene(mujoco.MjData(model))
        renderer.render()
        env = VecEnv(EnvSpec("wiping"), 2, workers=2)
        print("START", env.start_method, env.image_shape)
        learner = PPO(PPOConfig(num_envs=2, rollout_steps=8, minibatches=2, epochs=1,
                                total_steps=32), env, env.episode_steps)
        for _ in range(2):
            learner.iteration()
        env.close()
        print("DONE")
    """, tmp_path)
    assert "START forkserver (48, 48, 3)" in out and "DONE" in out


@needs_profile
@pytest.mark.parametrize("task,options", [
    ("path_following", {}), ("door", {}), ("wiping", {"observation": "image"}),
    ("wiping", {"observation": "lowdim"})], ids=["path_following", "door", "wiping_image",
                                                 "wiping_lowdim"])
def test_every_task_trains_with_two_workers(tmp_path, task, options):
    out, _ = _run_script(f"""
        from vicesbook.experiments.train import train
        table = train(task={task!r}, workers=2, steps=32, out={str(tmp_path / 'r')!r},
                      task_options={options!r}, ppo_options={TINY!r}, show_progress=False)
        print("ITERATIONS", len(table))
    """, tmp_path)
    assert "ITERATIONS 2" in out


def test_a_worker_that_cannot_build_its_environment_reports_the_error():
    start = time.perf_counter()
    with pytest.raises(ValueError, match="bogus"):
        VecEnv(EnvSpec("toy", options={"bogus": 1}), 2, workers=2)
    assert time.perf_counter() - start < 60


def test_start_method_choice(monkeypatch):
    monkeypatch.setenv("VICESBOOK_START_METHOD", "spawn")
    assert choose_start_method() == "spawn"
    assert choose_start_method("fork") == "fork"
    monkeypatch.setenv("VICESBOOK_START_METHOD", "threads")
    with pytest.raises(ValueError, match="unknown start method 'threads'"):
        choose_start_method()
