"""A tiny dm_env task for testing the learner in seconds: a 1-D point mass to steer to x = 0.

State (x, v); action u in [-1, 1] is a force; dynamics x'' = u (dt = 0.1 s, semi-implicit Euler);
reward -x^2 - 0.1 u^2 per step; 50 steps per episode (time limit: truncation); x0 ~ U(-1, 1).
Returning to x = 0 and staying there scores about -2; doing nothing scores about -17.
"""

from __future__ import annotations

import dm_env
import numpy as np
from dm_env import specs


class PointMass(dm_env.Environment):
    def __init__(self, seed: int = 0, horizon: int = 50, dt: float = 0.1) -> None:
        self.random_state = np.random.RandomState(seed)
        self.horizon, self.dt = horizon, dt
        self._t, self._x, self._v = 0, 0.0, 0.0

    def reset(self) -> dm_env.TimeStep:
        self._t, self._x, self._v = 0, float(self.random_state.uniform(-1, 1)), 0.0
        return dm_env.restart(self._obs())

    def step(self, action) -> dm_env.TimeStep:
        u = float(np.clip(np.asarray(action).reshape(-1)[0], -1, 1))
        self._v += u * self.dt
        self._x += self._v * self.dt
        self._t += 1
        reward = -(self._x**2) - 0.1 * u**2
        if self._t >= self.horizon:
            return dm_env.truncation(reward, self._obs())
        return dm_env.transition(reward, self._obs())

    def _obs(self) -> dict:
        return {"state": np.array([self._x, self._v])}

    def observation_spec(self):
        return {"state": specs.Array((2,), np.float64, name="state")}

    def action_spec(self):
        return specs.BoundedArray((1,), np.float64, -1.0, 1.0, name="force")
