"""Proximal Policy Optimization (Schulman et al., 2017) in one file, read top to bottom:
config -> normalisers -> networks -> pure GAE and loss -> the training loop -> the trained
policy (:class:`Policy`, what evaluations run).

The loop is the classic clipped-surrogate PPO with a Gaussian policy (state-independent
log-std), a separate value head, observation and reward normalisation, GAE that keeps time-limit
truncation apart from termination, optional value clipping, entropy bonus, gradient-norm
clipping and linear learning-rate annealing. Images (the wiping task's 48x48 RGB) go through a
small CNN whose features are concatenated with the low-dimensional observations.

Each iteration collects ``rollout_steps`` steps from every environment, *starting from fresh
episodes* seeded by ``(seed, iteration, env index)``. That makes an iteration a pure function of
the checkpoint before it, so ``resume`` is exact and a run is bit-identical for a given seed
and environment count, whatever the number of worker processes. Choose ``rollout_steps`` as a
multiple of the episode length so that no episode is cut (cut ones are bootstrapped as
truncations).

Episode statistics are an unbiased sample: of each environment's episodes in an iteration only
the first ``rollout_steps // episode_steps`` are logged (see :func:`unbiased_episodes`). Every
episode lasts at most ``episode_steps``, so these always finish inside the window, whatever their
lengths; logging every episode that happens to finish would over-count short (early-terminated)
episodes, because the one cut off at the window's end is more often a long one (measured: with
300-step episodes of which 30 % end at step 60 with success 0, the true success 0.700 is logged
as ~0.665). With ``rollout_steps < episode_steps`` no episode is logged (NaN statistics).
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import platform
import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from vicesbook.rl.workers import flatten


CNN_PRECISIONS = ("float32", "bfloat16")

# glibc malloc settings for the image encoder's updates (see keep_freed_memory): serve blocks
# up to 32 MiB (glibc's maximum) from the heap, and return freed heap memory to the system only
# above 1 GiB of it.
MALLOC_MMAP_THRESHOLD = 32 * 1024 * 1024
MALLOC_TRIM_THRESHOLD = 1024 * 1024 * 1024
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt's parameter numbers (malloc.h)


def keep_freed_memory() -> bool:
    """Let glibc keep the memory of freed tensors for the next ones (process-wide; True if
    applied, False where the C library is not glibc).

    A CNN gradient step allocates and frees activations of 10-23 MB. glibc serves such blocks with
    fresh ``mmap``s and gives freed memory back to the system, so every step page-faults its
    activations in again. With the two thresholds raised, the memory stays in the process: the
    wiping encoder's float32 gradient step (375 images) takes 12-15 % less time
    (``tests/benchmarks/bench_cnn.py``), with the same arithmetic and the same results, bit for bit
    (``tests/test_ppo.py``). The setting is process-wide and stays after the learner is gone;
    the process keeps its peak memory (a few hundred MB) until it ends.
    """
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(None)  # the process's own symbols, glibc's mallopt among them
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, MALLOC_MMAP_THRESHOLD)
                and libc.mallopt(_M_TRIM_THRESHOLD, MALLOC_TRIM_THRESHOLD))


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (defaults: the VICES lineage's baselines ppo2 template: 1024 steps per
    rollout, 16 minibatches, 6 epochs, lr 3e-4, gamma 0.99, lambda 0.95, clip 0.2, MLP 2 x 64).

    Departures from that template, the same for every action space (so the comparison between
    spaces is unaffected): ``init_log_std`` -0.5 (ppo2: 0, a policy std of 1 on actions in
    [-1, 1]); no value clipping (ppo2 clips the value update like the ratio; ``value_clip``
    turns it on); normalised rewards are not clipped to +-10 (ppo2's VecNormalize clips them).

    Attributes:
        total_steps: environment steps to train for (all environments together).
        num_envs: parallel environments, spread over the worker processes (4 over 2 workers
            amortises the inter-process latency on 2 cores).
        rollout_steps: steps per environment per iteration (None: 5 episode lengths).
        epochs: optimisation passes over each rollout.
        minibatches: minibatches per epoch.
        lr: Adam learning rate (annealed linearly to 0 if ``anneal_lr``).
        anneal_lr: linear learning-rate decay over the run.
        gamma: discount factor.
        gae_lambda: GAE lambda.
        clip: PPO ratio clip epsilon.
        value_clip: clip the value update to +-value_clip around the old value (None: off).
        ent_coef: entropy bonus coefficient.
        vf_coef: value-loss coefficient.
        max_grad_norm: global gradient-norm clip.
        hidden: MLP hidden sizes (tanh) of the actor and the critic.
        init_log_std: initial log standard deviation of the Gaussian policy.
        norm_obs: normalise low-dimensional observations by running mean / std (clipped +-10).
        norm_obs_init: centre the first rollout on its reset observations: the running mean
            starts at their mean (the variance keeps its prior of 1: four starts cannot estimate
            a scale), so that the first iteration does not train on uncentred observations (a
            tool height of ~1 m, quaternion components of ~0.7). False: the first rollout sees
            the raw observations (mean 0, variance 1 priors), as the reproduction campaign does
            (``data/campaign/plan.toml``: its runs keep one PPO version). Only iteration 0 is
            affected; from its update on the statistics are those of the rollouts.
        norm_reward: divide rewards by the running std of the discounted return.
        seed: seeds torch, the environments and everything random.
        torch_threads: torch intra-op threads in the learner.
        cnn_precision: ``float32`` (default) or ``bfloat16`` (image tasks: the encoder under
            CPU autocast, ~2.5x faster updates on CPUs with AMX / AVX512-BF16; see
            :class:`ImageEncoder`).
    """

    total_steps: int = 1_000_000
    num_envs: int = 4
    rollout_steps: int | None = None
    epochs: int = 6
    minibatches: int = 16
    lr: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    value_clip: float | None = None
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    hidden: tuple[int, ...] = (64, 64)
    init_log_std: float = -0.5
    norm_obs: bool = True
    norm_obs_init: bool = True
    norm_reward: bool = True
    seed: int = 0
    torch_threads: int = 1
    cnn_precision: str = "float32"

    def __post_init__(self) -> None:
        if self.cnn_precision not in CNN_PRECISIONS:
            raise ValueError(f"unknown cnn_precision {self.cnn_precision!r}; choose one of "
                             f"{', '.join(CNN_PRECISIONS)}")
        for name in ("total_steps", "num_envs", "epochs", "minibatches"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.rollout_steps is not None and self.rollout_steps < 1:
            raise ValueError(f"rollout_steps must be >= 1, got {self.rollout_steps}")

    @classmethod
    def from_dict(cls, values: dict) -> "PPOConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown PPO option(s) {', '.join(unknown)}; valid: "
                             f"{', '.join(sorted(names))}")
        values = dict(values)
        if "hidden" in values:
            values["hidden"] = tuple(values["hidden"])
        return cls(**values)


# the episode meters logged as metrics.csv's ``episode/<key>`` columns (``force_mean_all`` was
# logged as ``episode/force_mean`` before: vicesbook.experiments.rundir.RENAMED_METRICS)
EPISODE_KEYS = ("return", "length", "success", "energy", "force_mean_all", "force_max",
                "force_mean_contact", "force_p95", "contact_fraction", "energy_above_gravity",
                "joint_limit_hits", "collisions", "diverged")


def unbiased_episodes(per_env: list[list[dict]], rollout_steps: int,
                      episode_steps: int) -> list[dict]:
    """The first ``rollout_steps // episode_steps`` finished episodes of every environment, in
    environment order: a sample whose composition does not depend on episode lengths."""
    k = rollout_steps // max(int(episode_steps), 1)
    return [e for episodes in per_env for e in episodes[:k]]


def episode_statistics(episodes: list[dict]) -> dict:
    """Mean of every known episode meter over ``episodes`` (NaN when absent)."""
    row = {}
    for key in EPISODE_KEYS:
        vals = [float(e[key]) for e in episodes if key in e and e[key] is not None]
        row[f"episode/{key}"] = float(np.mean(vals)) if vals else float("nan")
    return row


class RunningMeanStd:
    """Running mean and variance (parallel algorithm of Chan et al.), float64."""

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        self.mean, self.var, self.count = np.zeros(shape), np.ones(shape), 1e-4

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).reshape(-1, *self.mean.shape)
        mean, var, n = x.mean(0), x.var(0), x.shape[0]
        delta, total = mean - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + var * n + delta**2 * self.count * n / total) / total
        self.count = total

    def state_dict(self) -> dict:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.mean, self.var, self.count = state["mean"], state["var"], state["count"]


def _mlp(sizes: list[int], out_gain: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        linear = nn.Linear(sizes[i], sizes[i + 1])
        last = i == len(sizes) - 2
        nn.init.orthogonal_(linear.weight, out_gain if last else math.sqrt(2))
        nn.init.zeros_(linear.bias)
        layers += [linear] if last else [linear, nn.Tanh()]
    return nn.Sequential(*layers)


class ImageEncoder(nn.Module):
    """48x48x3 uint8 -> 64 features: 3 conv layers (32-64-64, strides 2-2-1) and a linear.

    ``precision="bfloat16"`` runs the convolutions and the linear layer under CPU autocast
    (bfloat16 matmuls, float32 weights, optimiser and features out): on a CPU with AMX or
    AVX512-BF16 a gradient step of 375 images takes 64-77 ms against 176 ms in float32
    (``tests/benchmarks/bench_cnn.py``). Results differ from float32 at bfloat16's 3
    significant digits, so it is a speed option; the reproduction campaign uses float32, as
    the paper's TensorFlow code did."""

    def __init__(self, shape: tuple[int, int, int], features: int = 64,
                 precision: str = "float32") -> None:
        super().__init__()
        if precision not in CNN_PRECISIONS:
            raise ValueError(f"unknown cnn_precision {precision!r}; choose one of "
                             f"{', '.join(CNN_PRECISIONS)}")
        self.precision = precision
        h, w, c = shape
        self.conv = nn.Sequential(
            nn.Conv2d(c, 32, 5, stride=2), nn.ReLU(), nn.Conv2d(32, 64, 3, stride=2), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(), nn.Flatten())
        with torch.no_grad():
            n = self.conv(torch.zeros(1, c, h, w)).shape[1]
        self.out = nn.Sequential(nn.Linear(n, features), nn.ReLU())

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = image.permute(0, 3, 1, 2).float() / 255.0
        if self.precision == "float32":
            return self.out(self.conv(x))
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return self.out(self.conv(x)).float()


class Agent(nn.Module):
    """Gaussian actor (state-independent log-std) and critic, with an optional image encoder."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...],
                 init_log_std: float, image_shape: tuple[int, int, int] | None = None,
                 cnn_precision: str = "float32") -> None:
        super().__init__()
        self.encoder = ImageEncoder(image_shape, precision=cnn_precision) if image_shape else None
        width = obs_dim + (64 if image_shape else 0)
        self.actor = _mlp([width, *hidden, act_dim], 0.01)
        self.critic = _mlp([width, *hidden, 1], 1.0)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    def features(self, obs: torch.Tensor, image: torch.Tensor | None) -> torch.Tensor:
        if self.encoder is None:
            return obs
        return torch.cat((obs, self.encoder(image)), dim=-1)

    def forward(self, obs, image=None):
        x = self.features(obs, image)
        return self.actor(x), self.log_std.expand(x.shape[0], -1), self.critic(x).squeeze(-1)


def gaussian_log_prob(action, mean, log_std):
    """log N(action; mean, exp(log_std)^2), summed over action dimensions."""
    z = (action - mean) / log_std.exp()
    return (-0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def gaussian_entropy(log_std):
    return (log_std + 0.5 * math.log(2 * math.pi * math.e)).sum(-1)


def compute_gae(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray,
                terminations: np.ndarray, episode_ends: np.ndarray, gamma: float,
                lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation with truncation kept apart from termination.

    Shapes: all (T, N) (time, environment). ``next_values[t]`` is V of the observation that
    followed step t: for a step that ended an episode it is V(final observation), not V of the
    next episode's first observation. ``terminations[t]`` = 1 where the episode ended in a
    terminal state (no bootstrap); ``episode_ends[t]`` = 1 where it ended for any reason
    (termination or time-limit truncation): the advantage recursion stops there.

        delta_t = r_t + gamma (1 - term_t) V'_t - V_t
        A_t     = delta_t + gamma lam (1 - end_t) A_{t+1},      returns = A + V

    Returns ``(advantages, returns)``.
    """
    T = rewards.shape[0]
    advantages = np.zeros_like(rewards, dtype=np.float64)
    last = np.zeros(rewards.shape[1:], dtype=np.float64)
    for t in reversed(range(T)):
        # no bootstrap after a termination: a where, so that a non-finite V' there cannot leak
        bootstrap = np.where(terminations[t] > 0, 0.0, next_values[t])
        delta = rewards[t] + gamma * bootstrap - values[t]
        last = delta + gamma * lam * (1.0 - episode_ends[t]) * last
        advantages[t] = last
    return advantages, advantages + values


def ppo_loss(new_log_prob, old_log_prob, advantages, new_values, old_values, returns, entropy,
             clip: float, value_clip: float | None, ent_coef: float, vf_coef: float):
    """Clipped-surrogate PPO loss; returns ``(loss, stats)``.

        ratio = exp(logp - logp_old)
        L_pi  = -mean(min(ratio A, clip(ratio, 1 - eps, 1 + eps) A))
        L_v   = 0.5 mean((V - R)^2)   [or the max with the clipped value's error]
        loss  = L_pi + vf_coef L_v - ent_coef mean(H)
    """
    log_ratio = new_log_prob - old_log_prob
    ratio = log_ratio.exp()
    pg_loss = -torch.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages).mean()
    v_err = (new_values - returns).pow(2)
    if value_clip is not None:
        clipped = old_values + (new_values - old_values).clamp(-value_clip, value_clip)
        v_err = torch.max(v_err, (clipped - returns).pow(2))
    v_loss = 0.5 * v_err.mean()
    ent = entropy.mean()
    loss = pg_loss + vf_coef * v_loss - ent_coef * ent
    with torch.no_grad():
        stats = {"losses/policy": pg_loss.item(), "losses/value": v_loss.item(),
                 "losses/entropy": ent.item(),
                 "losses/approx_kl": ((ratio - 1) - log_ratio).mean().item(),
                 "losses/clip_fraction": ((ratio - 1).abs() > clip).float().mean().item()}
    return loss, stats


class PPO:
    """The learner: agent, optimiser, normalisers and one ``iteration()`` of PPO on a VecEnv.

    ``vec_env`` must offer ``reset(seeds)``, ``step(actions)`` and the attributes ``obs_dim``,
    ``act_dim``, ``image_shape`` (see :mod:`vicesbook.rl.workers`).
    """

    def __init__(self, config: PPOConfig, vec_env, episode_steps: int) -> None:
        self.config, self.env = config, vec_env
        torch.manual_seed(config.seed)
        if vec_env.image_shape:  # large activations: keep their memory between steps
            keep_freed_memory()
        self.agent = Agent(vec_env.obs_dim, vec_env.act_dim, config.hidden, config.init_log_std,
                           vec_env.image_shape, config.cnn_precision)
        self.optimizer = torch.optim.Adam(self.agent.parameters(), lr=config.lr, eps=1e-5)
        self.obs_rms = RunningMeanStd((vec_env.obs_dim,))
        self.ret_rms = RunningMeanStd(())
        self.episode_steps = int(episode_steps)
        self.rollout_steps = config.rollout_steps or 5 * episode_steps
        self.batch = self.rollout_steps * config.num_envs
        if self.batch < 2 * config.minibatches:
            raise ValueError(f"a batch of {self.batch} samples (rollout_steps x num_envs) cannot "
                             f"be split into {config.minibatches} minibatches of >= 2 samples; "
                             f"lower minibatches or raise rollout_steps / num_envs")
        self.iterations = max(1, math.ceil(config.total_steps / self.batch))
        self.iteration_done = 0
        self.generator = torch.Generator().manual_seed(config.seed)

    # -- normalisation -------------------------------------------------------------------------
    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if not self.config.norm_obs:
            return obs
        return np.clip((obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + 1e-8), -10, 10)

    @torch.no_grad()
    def act(self, obs: np.ndarray, image: np.ndarray | None, deterministic: bool = False):
        """Sample (or, deterministic, take the mean) actions for *raw* observations."""
        return self._act(self.normalize(obs), image, deterministic)

    @torch.no_grad()
    def _act(self, norm_obs: np.ndarray, image: np.ndarray | None, deterministic: bool = False):
        o = torch.as_tensor(norm_obs, dtype=torch.float32)
        img = torch.as_tensor(image) if image is not None else None
        mean, log_std, value = self.agent(o, img)
        if deterministic:
            action = mean
        else:
            noise = torch.randn(mean.shape, generator=self.generator)
            action = mean + log_std.exp() * noise
        return action.numpy(), gaussian_log_prob(action, mean, log_std).numpy(), value.numpy()

    @torch.no_grad()
    def value(self, obs: np.ndarray, image: np.ndarray | None) -> np.ndarray:
        img = torch.as_tensor(image) if image is not None else None
        return self.agent(torch.as_tensor(self.normalize(obs), dtype=torch.float32), img)[2].numpy()

    # -- one iteration -------------------------------------------------------------------------
    def collect(self) -> tuple[dict, list[list[dict]]]:
        """One rollout: the batch, and every finished episode's summary per environment."""
        cfg, env, T, N = self.config, self.env, self.rollout_steps, self.config.num_envs
        seeds = [int(np.random.SeedSequence([cfg.seed, self.iteration_done, i]).generate_state(1)[0])
                 for i in range(N)]
        obs, image = env.reset(seeds)
        if self.iteration_done == 0 and cfg.norm_obs and cfg.norm_obs_init:
            self.obs_rms.mean = np.asarray(obs, dtype=np.float64).mean(0)
        buf = {k: [] for k in ("obs", "raw_obs", "image", "action", "logp", "value", "reward",
                               "ret", "next_value", "term", "end")}
        ret = np.zeros(N)
        episodes: list[list[dict]] = [[] for _ in range(N)]
        for _ in range(T):
            norm_obs = self.normalize(obs)  # the stats stay fixed during a rollout
            action, logp, value = self._act(norm_obs, image)
            nxt_obs, nxt_image, reward, term, trunc, final_obs, final_image, infos = env.step(action)
            end = term | trunc
            # V(s_{t+1}) of *this* episode: the next step's value, except where an episode ended
            # (then V of its final observation; filled in below) -- one forward pass per step
            next_value = np.full(N, np.nan)
            if end.any():
                next_value[end] = self.value(final_obs[end],
                                             final_image[end] if final_image is not None else None)
            ret = ret * cfg.gamma + reward  # discounted return so far, for the reward scale
            buf["ret"].append(ret.copy())
            ret[end] = 0.0
            buf["raw_obs"].append(obs)
            for key, val in (("obs", norm_obs), ("image", image), ("action", action), ("logp", logp),
                             ("value", value), ("reward", reward), ("next_value", next_value),
                             ("term", term), ("end", end)):
                buf[key].append(val)
            for i, info in enumerate(infos):
                if info is not None:
                    episodes[i].append(info)
            obs, image = nxt_obs, nxt_image
        data = {k: (np.stack(v) if v[0] is not None else None) for k, v in buf.items()}
        following = np.concatenate((data["value"][1:], self.value(obs, image)[None]), axis=0)
        data["next_value"] = np.where(data["end"], data["next_value"], following)
        if cfg.norm_obs:
            self.obs_rms.update(data["raw_obs"].reshape(-1, env.obs_dim))
        if cfg.norm_reward:  # one scale per rollout: the running std of the discounted return
            self.ret_rms.update(data["ret"].ravel())
            data["reward"] = data["reward"] / np.sqrt(self.ret_rms.var + 1e-8)
        return data, episodes

    def update(self, data: dict) -> dict:
        cfg = self.config
        adv, returns = compute_gae(data["reward"], data["value"], data["next_value"],
                                   data["term"].astype(float), data["end"].astype(float),
                                   cfg.gamma, cfg.gae_lambda)
        flat = lambda x: torch.as_tensor(x.reshape(self.batch, *x.shape[2:]))  # noqa: E731
        obs = torch.as_tensor(data["obs"].reshape(self.batch, -1), dtype=torch.float32)
        image = flat(data["image"]) if data["image"] is not None else None
        act, old_logp = flat(data["action"]).float(), flat(data["logp"]).float()
        old_v, adv_t, ret_t = flat(data["value"]).float(), flat(adv).float(), flat(returns).float()
        if cfg.anneal_lr:
            frac = 1.0 - self.iteration_done / self.iterations
            for group in self.optimizer.param_groups:
                group["lr"] = frac * cfg.lr
        stats: dict[str, list[float]] = {}
        for _ in range(cfg.epochs):
            perm = torch.randperm(self.batch, generator=self.generator)
            # exactly `minibatches` parts (sizes differ by at most one sample); a leftover
            # minibatch of one sample would make the advantage std NaN
            for idx in torch.tensor_split(perm, cfg.minibatches):
                mean, log_std, v = self.agent(obs[idx], image[idx] if image is not None else None)
                a = adv_t[idx]
                a = (a - a.mean()) / (a.std() + 1e-8)
                loss, s = ppo_loss(gaussian_log_prob(act[idx], mean, log_std), old_logp[idx], a,
                                   v, old_v[idx], ret_t[idx], gaussian_entropy(log_std),
                                   cfg.clip, cfg.value_clip, cfg.ent_coef, cfg.vf_coef)
                self.optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.agent.parameters(), cfg.max_grad_norm)
                self.optimizer.step()
                for k, val in s.items():
                    stats.setdefault(k, []).append(val)
        out = {k: float(np.mean(v)) for k, v in stats.items()}
        out["charts/learning_rate"] = self.optimizer.param_groups[0]["lr"]
        out["charts/policy_std"] = float(self.agent.log_std.detach().exp().mean())
        return out

    def iteration(self) -> dict:
        """Collect one rollout, update, and return the iteration's metrics row."""
        t0 = time.perf_counter()
        data, per_env = self.collect()
        episodes = unbiased_episodes(per_env, self.rollout_steps, self.episode_steps)
        t1 = time.perf_counter()
        row = self.update(data)
        t2 = time.perf_counter()
        self.iteration_done += 1
        row.update({"iteration": self.iteration_done, "env_steps": self.iteration_done * self.batch,
                    "charts/fps": self.batch / (t2 - t0),
                    "charts/rollout_fps": self.batch / (t1 - t0),
                    "charts/episodes": len(episodes),
                    "charts/episodes_finished": sum(len(e) for e in per_env)})
        row.update(episode_statistics(episodes))
        return row

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"agent": self.agent.state_dict(), "optimizer": self.optimizer.state_dict(),
                "obs_rms": self.obs_rms.state_dict(), "ret_rms": self.ret_rms.state_dict(),
                "iteration_done": self.iteration_done, "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.agent.load_state_dict(state["agent"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.obs_rms.load_state_dict(state["obs_rms"])
        self.ret_rms.load_state_dict(state["ret_rms"])
        self.iteration_done = state["iteration_done"]
        self.generator.set_state(state["generator"])


# -- a trained policy --------------------------------------------------------------------------
class Policy:
    """A trained policy as a function ``observation dict -> action``: the agent's mean action
    (deterministic), clipped to [-1, 1], on the observation normalised as in training.

    :meth:`from_checkpoint` builds one from a loaded checkpoint dict (reading the file is the
    experiments' job: :func:`vicesbook.experiments.rundir.load_checkpoint`, or
    :func:`vicesbook.experiments.evaluate.load_policy` for both steps)."""

    def __init__(self, agent: Agent, obs_rms: RunningMeanStd, config: PPOConfig,
                 env_spec: dict) -> None:
        self.agent, self.obs_rms, self.config, self.env_spec = agent, obs_rms, config, env_spec
        self.agent.eval()

    @classmethod
    def from_checkpoint(cls, ckpt: dict, source: str = "the checkpoint") -> "Policy":
        """The policy of a checkpoint written by training; a ``ValueError`` naming ``source``
        (e.g. its path) when its format differs from this code's."""
        try:
            cfg = PPOConfig.from_dict(ckpt["ppo_config"])
            env_spec = ckpt["env_spec"]
            agent = Agent(ckpt["obs_dim"], ckpt["act_dim"], cfg.hidden, cfg.init_log_std,
                          tuple(ckpt["image_shape"]) if ckpt["image_shape"] else None,
                          cfg.cnn_precision)
            agent.load_state_dict(ckpt["learner"]["agent"])
        except (KeyError, ValueError, RuntimeError) as e:
            raise ValueError(f"{source} was written by a vicesbook whose checkpoint format "
                             f"differs from this one (code version "
                             f"{ckpt.get('code_version', 'unknown')}): "
                             f"{type(e).__name__}: {e}") from None
        obs_rms = RunningMeanStd((ckpt["obs_dim"],))
        obs_rms.load_state_dict(ckpt["learner"]["obs_rms"])
        return cls(agent, obs_rms, cfg, env_spec)

    @torch.no_grad()
    def __call__(self, observation: dict) -> np.ndarray:
        vec, image = flatten(observation)
        if self.config.norm_obs:
            vec = np.clip((vec - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + 1e-8), -10, 10)
        img = torch.as_tensor(image[None]) if image is not None else None
        mean, _, _ = self.agent(torch.as_tensor(vec[None], dtype=torch.float32), img)
        return np.clip(mean[0].numpy().astype(np.float64), -1.0, 1.0)
