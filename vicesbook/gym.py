"""A Gymnasium face for every task x robot x action space: :func:`make` returns a ``gymnasium.Env``.

For users of Stable-Baselines3, CleanRL, TorchRL and other Gymnasium-based libraries::

    import vicesbook.gym
    env = vicesbook.gym.make("door", robot="panda", action_space="vices", render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

gymnasium is an optional extra (``pip install -e ".[gym]"``): ``import vicesbook`` and
``import vicesbook.gym`` work without it; :func:`make` then raises an ``ImportError`` that says
how to install it.

Conventions:

* **Actions**: a float32 ``Box(-1, 1, (dim,))``, the action space's normalised layout (its
  ``describe_layout()``: e.g. vices' ``delta_pos[3] + delta_ori[3] + stiffness[6] +
  damping_ratio[6]``). Actions outside [-1, 1] are clipped to it (as the dm_env face's
  ``validate`` expects them inside).
* **Observations**: a ``Dict`` of the task's observables (``flatten_observation=False``, the
  default): float32 ``Box(-inf, inf)`` for the vectors and a uint8 ``Box(0, 255, (48, 48, 3))``
  for wiping's camera ``image``; or (``flatten_observation=True``) one float32 ``Box``, the
  concatenation of the Dict's entries in its (sorted) key order, as
  ``gymnasium.spaces.flatten`` makes it (an image enters as its raw 0-255 values, row-major).
* **terminated vs truncated**: dm_env ends an episode with discount 0 at a termination (a joint
  limit, an arm-link collision in wiping, the stain wiped off, a physics divergence) and with
  discount 1 at the time limit. ``terminated`` is ``last and discount == 0``; ``truncated`` is
  ``last and discount > 0`` (a termination at the time-limit step counts as terminated).
* **Seeding**: ``reset(seed=s)`` re-seeds the composer environment's ``numpy.random.RandomState``
  in place with ``s`` (the one every episode initialisation draws from), so the same seed gives
  the same episode, and it gives the episode that ``vicesbook.tasks.make(..., seed=s).reset()``
  starts with. ``reset()`` without a seed continues the stream. ``make(seed=...)`` seeds the
  stream at construction (None, the default: fresh entropy).
* **info**: ``success`` (the paper's per-task success so far), ``reward_terms`` (the step's
  named reward terms), ``discount`` (dm_env's), and at the last step ``meters`` (the episode's
  meter summary, see :mod:`vicesbook.tasks.meters`).
* **render**: ``render_mode="rgb_array"`` renders the task's ``video_camera`` (the overview, or
  the door's side view) at ``render_size`` = (height, width), 240 x 320 by default, uint8.
* ``close()`` frees the physics and the task's offscreen renderer; it is safe to call twice.
"""

from __future__ import annotations

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError:  # the optional extra is not installed: make() says how to install it
    gymnasium = None
    spaces = None

INSTALL_HINT = ('vicesbook.gym needs gymnasium, an optional extra: pip install -e ".[gym]" from '
                'the repository (or pip install "gymnasium>=1.0"; environment.txt pins the '
                'tested version)')
RENDER_SIZE = (240, 320)  # px (height, width) of render(): modest, ~4 ms a frame with EGL
RENDER_FPS = 20  # one frame per control step (50 ms)


def _require_gymnasium() -> None:
    if gymnasium is None:
        raise ImportError(INSTALL_HINT)


def make(task: str, robot: str = "panda", action_space: str = "vices",
         flatten_observation: bool = False, render_mode: str | None = None,
         render_size: tuple[int, int] = RENDER_SIZE, seed: int | None = None,
         **options) -> "VicesEnv":
    """Build ``task`` x ``robot`` x ``action_space`` as a ``gymnasium.Env``.

    Args:
        task, robot, action_space, options: as :func:`vicesbook.tasks.make` (e.g.
            ``observation="lowdim"`` for wiping, ``time_limit=...``, ``profile=...``).
        flatten_observation: one flat float32 Box instead of a Dict (see the module docstring).
        render_mode: None or ``"rgb_array"``.
        render_size: (height, width) of ``render()``'s frames, px.
        seed: seeds the episode stream at construction; ``reset(seed=)`` re-seeds it.
    """
    _require_gymnasium()
    return VicesEnv(task, robot=robot, action_space=action_space,
                    flatten_observation=flatten_observation, render_mode=render_mode,
                    render_size=render_size, seed=seed, **options)


def _space_of(spec) -> "spaces.Box":
    shape = tuple(int(n) for n in spec.shape)
    if np.dtype(spec.dtype) == np.uint8:
        return spaces.Box(0, 255, shape=shape, dtype=np.uint8)
    return spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)


_Base = gymnasium.Env if gymnasium is not None else object


class VicesEnv(_Base):
    """A ``gymnasium.Env`` around a :class:`vicesbook.tasks.ControlledEnvironment` (build it with
    :func:`make`). ``dm_env``, ``task`` and ``physics`` give the underlying objects."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, task: str, robot: str = "panda", action_space: str = "vices",
                 flatten_observation: bool = False, render_mode: str | None = None,
                 render_size: tuple[int, int] = RENDER_SIZE, seed: int | None = None,
                 **options) -> None:
        _require_gymnasium()
        from vicesbook.tasks import make as make_dm_env

        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}; choose None or "
                             f"{', '.join(self.metadata['render_modes'])}")
        self.task_name, self.robot, self.action_space_name = task, robot, action_space
        self._env = make_dm_env(task, robot=robot, action_space=action_space, seed=seed,
                                **options)
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self.flatten_observation = bool(flatten_observation)
        dim = int(self._env.action_spec().shape[0])
        self.action_space = spaces.Box(-1.0, 1.0, shape=(dim,), dtype=np.float32)
        self._dict_space = spaces.Dict({name: _space_of(spec)
                                        for name, spec in self._env.observation_spec().items()})
        self.observation_space = (spaces.flatten_space(self._dict_space)
                                  if self.flatten_observation else self._dict_space)
        self._needs_reset = True
        self._closed = False

    # --- the underlying objects -----------------------------------------------------------------
    @property
    def dm_env(self):
        """The composer (dm_env) environment."""
        return self._env

    @property
    def task(self):
        return self._env.task

    @property
    def physics(self):
        return self._env.physics

    # --- conversion -----------------------------------------------------------------------------
    def _observation(self, observation: dict):
        obs = {name: np.array(observation[name], dtype=space.dtype, copy=True)
               for name, space in self._dict_space.spaces.items()}
        if self.flatten_observation:
            return spaces.flatten(self._dict_space, obs).astype(np.float32, copy=False)
        return obs

    def _info(self, last: bool, discount: float | None) -> dict:
        task = self._env.task
        record = task.step_record()
        info = {"success": record.success,
                "reward_terms": {k: float(v) for k, v in record.reward_terms.items()}}
        if discount is not None:
            info["discount"] = float(discount)
        if last:
            info["meters"] = task.episode_summary()
        return info

    # --- gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            rs = self._env.random_state
            try:
                rs.seed(seed)  # the same stream as numpy.random.RandomState(seed)
            except ValueError:  # a seed beyond RandomState's 32-bit range
                rs.seed(np.random.SeedSequence(seed).generate_state(4))
        ts = self._env.reset()
        self._needs_reset = False
        return self._observation(ts.observation), self._info(False, None)

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("call reset() before step() (and after an episode ends)")
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(self.action_space.shape),
                         -1.0, 1.0)
        ts = self._env.step(action)
        last = bool(ts.last())
        discount = float(ts.discount)
        terminated = last and discount == 0.0
        truncated = last and not terminated
        self._needs_reset = last
        return (self._observation(ts.observation), float(ts.reward), terminated, truncated,
                self._info(last, discount))

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; make the environment "
                                  "with render_mode='rgb_array'")
            return None
        height, width = self.render_size
        camera = getattr(self._env.task, "video_camera", "overview")
        return np.asarray(self._env.physics.render(height, width, camera_id=camera),
                          dtype=np.uint8)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        close_renderers = getattr(self._env.task, "close_renderers", None)
        if close_renderers is not None:  # the wiping task's offscreen renderers
            close_renderers()
        self._env.close()


__all__ = ["INSTALL_HINT", "RENDER_SIZE", "VicesEnv", "make"]
