"""Rollout workers: environments stepped in parallel processes, one per core by default.

An :class:`EnvSpec` names what to build (a task from :func:`vicesbook.tasks.make`, or the toy
task), so that worker processes can build their own copy. :class:`VecEnv` flattens dict
observations into one float vector (keys in sorted order, except ``image``, kept apart as uint8)
and auto-resets finished episodes, returning the final observation for truncation bootstrapping
and the episode's summary (return, length and the task's meters).

With ``workers=0`` everything runs in the calling process (tests, notebooks). Results do not
depend on the number of workers: each environment is stepped in the same order either way.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass(frozen=True)
class EnvSpec:
    """What to build: ``task`` (a vicesbook task name or ``toy``), robot, action space, options."""

    task: str
    robot: str = "panda"
    action_space: str = "vices"
    options: dict = field(default_factory=dict)

    def make(self, seed: int = 0):
        if self.task == "toy":
            from vicesbook.rl.toy import PointMass
            return PointMass(seed=seed, **self.options)
        from vicesbook.tasks import make
        return make(self.task, self.robot, self.action_space, seed=seed, **self.options)

    def to_dict(self) -> dict:
        return asdict(self)


def flatten(observation: dict) -> tuple[np.ndarray, np.ndarray | None]:
    keys = sorted(k for k in observation if k != "image")
    vec = np.concatenate([np.asarray(observation[k], dtype=np.float64).ravel() for k in keys])
    return vec, observation.get("image")


class _Runner:
    """Steps a list of environments; lives in a worker process or in the caller."""

    def __init__(self, spec: EnvSpec, indices: list[int]) -> None:
        self.envs = [spec.make(seed=i) for i in indices]
        self.returns = np.zeros(len(indices))
        self.lengths = np.zeros(len(indices), dtype=int)

    def reset(self, seeds):
        out = []
        for i, (env, seed) in enumerate(zip(self.envs, seeds)):
            env.random_state.seed(seed)
            self.returns[i], self.lengths[i] = 0.0, 0
            out.append(flatten(env.reset().observation))
        return out

    def step(self, actions):
        out = []
        for i, (env, action) in enumerate(zip(self.envs, actions)):
            ts = env.step(np.clip(action, -1.0, 1.0))  # the action space would clip anyway
            self.returns[i] += ts.reward
            self.lengths[i] += 1
            obs, img = flatten(ts.observation)
            info = None
            if ts.last():
                term = ts.discount == 0.0
                info = {"return": float(self.returns[i]), "length": int(self.lengths[i])}
                summary = getattr(getattr(env, "task", None), "episode_summary", None)
                if summary is not None:
                    info.update(summary())
                self.returns[i], self.lengths[i] = 0.0, 0
                final = (obs, img)
                obs, img = flatten(env.reset().observation)
            else:
                term, final = False, (obs, img)
            out.append((obs, img, float(ts.reward), bool(term), bool(ts.last() and not term),
                        final[0], final[1], info))
        return out

    def close(self):
        for env in self.envs:
            env.close()


def _worker(conn, spec: EnvSpec, indices: list[int]) -> None:
    import os
    os.environ.setdefault("MUJOCO_GL", "egl")
    runner = _Runner(spec, indices)
    while True:
        cmd, arg = conn.recv()
        if cmd == "close":
            runner.close()
            conn.close()
            return
        try:
            conn.send(("ok", getattr(runner, cmd)(arg)))
        except Exception as e:  # report, do not hang the learner
            conn.send(("error", repr(e)))


class VecEnv:
    """``num_envs`` environments over ``workers`` processes (0: in-process)."""

    def __init__(self, spec: EnvSpec, num_envs: int, workers: int | None = None) -> None:
        self.spec, self.num_envs = spec, num_envs
        workers = min(num_envs, len(os.sched_getaffinity(0))) if workers is None else workers
        self.workers = workers
        probe = spec.make(seed=0)
        vec, img = flatten(probe.reset().observation)
        self.obs_dim, self.act_dim = vec.size, probe.action_spec().shape[0]
        self.image_shape = tuple(img.shape) if img is not None else None
        self.episode_steps = _episode_steps(probe)
        probe.close()
        if workers == 0:
            self._local = _Runner(spec, list(range(num_envs)))
            self._groups = [list(range(num_envs))]
            return
        self._local = None
        self._groups = [list(g) for g in np.array_split(np.arange(num_envs), workers)]
        # fork: fast, and works from scripts and notebooks alike (spawn would need a
        # ``__main__`` guard); workers never touch torch, so forking a torch process is safe
        ctx = mp.get_context("fork")
        self._conns, self._procs = [], []
        for group in self._groups:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, spec, group), daemon=True)
            proc.start()
            self._conns.append(parent)
            self._procs.append(proc)

    def _call(self, cmd: str, per_env: list):
        if self._local is not None:
            results = getattr(self._local, cmd)(per_env)
        else:
            for conn, group in zip(self._conns, self._groups):
                conn.send((cmd, [per_env[i] for i in group]))
            results = []
            for conn in self._conns:
                status, value = conn.recv()
                if status != "ok":
                    raise RuntimeError(f"environment worker failed in {cmd}: {value}")
                results += value
        return results

    def reset(self, seeds: list[int]):
        results = self._call("reset", list(seeds))
        obs = np.stack([r[0] for r in results])
        images = np.stack([r[1] for r in results]) if results[0][1] is not None else None
        return obs, images

    def step(self, actions: np.ndarray):
        results = self._call("step", list(actions))
        cols = list(zip(*results))
        stack = lambda c: np.stack(c) if c[0] is not None else None  # noqa: E731
        return (np.stack(cols[0]), stack(cols[1]), np.array(cols[2]), np.array(cols[3]),
                np.array(cols[4]), np.stack(cols[5]), stack(cols[6]), list(cols[7]))

    def close(self) -> None:
        if self._local is not None:
            self._local.close()
            return
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)


def _episode_steps(env) -> int:
    """Control steps per episode from the task's time limit (or the toy task's horizon)."""
    task = getattr(env, "task", None)
    if task is not None and hasattr(task, "time_limit"):
        return int(round(task.time_limit / task.control_timestep))
    return int(env.horizon)
