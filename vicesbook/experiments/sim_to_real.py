"""The paper's sim-to-real wiping protocol (section V-C), run on the stand-in ``panda_real``.

The paper ran its best VICES wiping policy, unchanged, on a real Panda: "We initialize the robot
to the same location and run ten trials each with a different part of the whiteboard painted
... We assume a successful trial when the robot wipes more than 3/4 of the painted line. The
robot wipes successfully the board in 8 of the 10 trials. In one of the failed trials the robot
moved abruptly and triggered the safety mechanism." Its images were the composite of a colour
segmentation of the real camera's image onto a simulator render that tracks the robot.

:func:`protocol` does the same with ``robot="panda_real"`` (see
:mod:`vicesbook.control.real_proxy`: perturbed masses, 4 x joint damping and friction, 4 ms
latency, torque and encoder noise, datasheet torque limits, the 40 N safety stop) and the wiping
task's ``image_pipeline="real_proxy"`` (see :mod:`vicesbook.tasks.wiping`):

* every trial starts from the same place: the pad at its home position (``start_offset`` (0, 0),
  ``start_noise`` 0), one table (``table_drop`` 7 cm below the pad, the middle of training's 4-10
  cm; ``table_friction`` 0.5, a felt eraser on a whiteboard, inside training's 0.1-1.0);
* trial i draws its stain from seed ``seed + i`` (the same stain the simulator draws for that
  seed), so each trial paints a different line;
* success: more than ``success_fraction`` = 3/4 of the stain wiped;
* reported: successes out of the trials, safety stops, and per trial the force traces of the
  paper's Fig. 6 (height of the pad over the table, and the net contact force the robot applies
  to the table in x, y and z, per control step), plus F (the meters' summed contact-force
  magnitude) at every 2 ms substep.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from vicesbook.experiments.provenance import portable_path

SUCCESS_FRACTION = 0.75  # paper: "more than 3/4 of the painted line"
TRIALS = 10
TABLE_DROP = 0.07  # m: one table, 7 cm below the pad's home (training draws 4-10 cm)
TABLE_FRICTION = 0.5  # one whiteboard (training draws 0.1-1.0)


@dataclass
class SimToRealResult:
    """What :func:`protocol` returns.

    Attributes:
        successes: trials with more than ``success_fraction`` of the stain wiped.
        safety_stops: trials that the 40 N safety stop ended.
        trials: one row per trial: ``trial``, ``seed``, ``wiped_fraction``, ``success``,
            ``safety_stop``, ``steps``, ``return`` and the episode meters (``force_max``,
            ``force_mean_contact``, ``energy``, ``joint_limit_hits``, ...).
        traces: one table per trial, a row per control step: ``step``, ``time`` (s),
            ``height`` (pad face over the table top, m), ``force_x``, ``force_y``, ``force_z``
            (net contact force of the robot on the table, world axes, N), ``force_max`` (the
            step's peak F, N), ``wiped_fraction``.
        forces: per trial, F at every 2 ms substep (N), the meters' trace.
        settings: the protocol's settings (checkpoint, robot, pipeline, table, seeds).
    """

    successes: int
    safety_stops: int
    trials: pd.DataFrame
    traces: list[pd.DataFrame] = field(repr=False)
    forces: list[np.ndarray] = field(repr=False)
    settings: dict = field(default_factory=dict)

    @property
    def n_trials(self) -> int:
        return len(self.trials)

    def summary(self) -> str:
        return (f"{self.successes}/{self.n_trials} trials wiped more than "
                f"{self.settings.get('success_fraction', SUCCESS_FRACTION):.0%} of the stain; "
                f"{self.safety_stops} safety stop(s) (paper, real Panda: 8/10, 1 safety stop)")

    def plot(self, trials=None, axes=None):
        """The paper's Fig. 6 per trial: pad height over the table, and the force on the
        table in x, y, z, against time. Returns the matplotlib figure."""
        import matplotlib.pyplot as plt

        trials = range(self.n_trials) if trials is None else trials
        if axes is None:
            fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
        else:
            fig = axes[0].figure
        for i in trials:
            tr = self.traces[i]
            row = self.trials.iloc[i]
            label = f"trial {i}: {row['wiped_fraction']:.0%}" + \
                (" (safety stop)" if row["safety_stop"] else "")
            axes[0].plot(tr["time"], tr["height"], label=label)
            for ax, key in zip(axes[1:], ("force_x", "force_y", "force_z")):
                ax.plot(tr["time"], tr[key])
        axes[0].set_ylabel("height over table (m)")
        for ax, key in zip(axes[1:], ("x", "y", "z")):
            ax.set_ylabel(f"force {key} (N)")
        axes[-1].set_xlabel("time (s)")
        axes[0].legend(fontsize=7, ncol=2)
        return fig


def protocol(checkpoint: str | Path | dict, trials: int = TRIALS, seed: int = 0,
             robot: str = "panda_real", image_pipeline: str = "real_proxy",
             table_drop: float = TABLE_DROP, table_friction: float = TABLE_FRICTION,
             success_fraction: float = SUCCESS_FRACTION,
             time_limit: float | None = None,
             stop_window: float | None = None) -> SimToRealResult:
    """Run the paper's 10-trial sim-to-real wiping protocol for a wiping checkpoint.

    Args:
        checkpoint: a wiping run's ``checkpoint.pt`` (or the loaded dict); any action space.
        trials: number of trials (the paper: 10), each with its own stain (seed ``seed + i``).
        seed: the first trial's stain seed.
        robot: ``panda_real`` (the stand-in real robot), or any simulated arm for a baseline.
        image_pipeline: ``real_proxy`` (the paper's segmentation composite) or ``sim``; only
            for image policies (a ``lowdim`` ablation policy sees the stain directly).
        table_drop, table_friction: the one table every trial runs on.
        success_fraction: a trial succeeds when more than this fraction is wiped.
        time_limit: episode length, s (default the run's settings' horizon: paper_text
            15 s, lineage 51.2 s; shorter for quick tests).
        stop_window: s; the safety stop reads the contact force averaged over this window
            (default the arm's ``RealProxySpec.safety_stop_window``: one 2 ms sample).

    The policy runs its mean action (deterministic), as :func:`vicesbook.experiments.evaluate.
    evaluate` does.
    """
    from vicesbook.experiments.evaluate import load_run_policy
    from vicesbook.tasks import make

    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    policy, spec = load_run_policy(checkpoint, "run the sim-to-real protocol on", "wiping")
    options = dict(spec.get("options") or {})
    options.update(start_noise=0.0, start_offset=(0.0, 0.0), table_drop=float(table_drop),
                   table_friction=float(table_friction))
    if options.get("observation", "image") == "image":
        options["image_pipeline"] = image_pipeline
    if time_limit is not None:
        options["time_limit"] = float(time_limit)
    env = make("wiping", robot=robot, action_space=spec["action_space"], seed=seed, **options)
    task = env.task
    if stop_window is not None:
        if not task.controller.has_safety_stop:
            raise ValueError(f"stop_window needs the sim-to-real proxy (robot 'panda_real'); "
                             f"{robot!r} has no safety stop")
        if not stop_window > 0:
            raise ValueError(f"stop_window must be > 0 s, got {stop_window!r}")
        task.set_safety_stop_window(float(stop_window))
    rows, traces, forces = [], [], []
    try:
        for i in range(trials):
            row, trace = _trial(env, policy, i, seed + i, success_fraction)
            rows.append(row)
            traces.append(trace)
            forces.append(task.meters.forces.copy())
    finally:
        close_renderers = getattr(task, "close_renderers", None)
        if close_renderers is not None:
            close_renderers()
        env.close()
    table = pd.DataFrame(rows)
    settings = {"checkpoint": portable_path(checkpoint) if not isinstance(checkpoint, dict)
                else None, "robot": robot, "action_space": spec["action_space"],
                "trained_on": spec["robot"], "image_pipeline": options.get("image_pipeline"),
                "table_drop": float(table_drop), "table_friction": float(table_friction),
                "seeds": list(range(seed, seed + trials)), "success_fraction": success_fraction,
                "time_limit": options.get("time_limit"),
                "stop_window": getattr(task.controller, "safety_stop_window", None)}
    return SimToRealResult(successes=int(table["success"].sum()),
                           safety_stops=int(table["safety_stop"].sum()), trials=table,
                           traces=traces, forces=forces, settings=settings)


def _trial(env, policy, trial: int, seed: int, success_fraction: float
           ) -> tuple[dict, pd.DataFrame]:
    """Trial ``trial`` of the protocol, on stain seed ``seed``: its summary row and its per-step trace
    (height above the table, net contact force, the step's peak force, wiped fraction, pad
    position)."""
    task = env.task
    env.random_state.seed(seed)  # the stream numpy.random.RandomState(seed) gives
    ts = env.reset()
    total, step, steps = 0.0, 0, []
    while not ts.last():
        ts = env.step(policy(ts.observation))
        total += float(ts.reward)
        step += 1
        record = task.step_record()
        pad = record.ee_pos[-1]
        net = task.contact_net_force()
        steps.append({"step": step, "time": env.physics.time(),
                      "height": float(env.physics.bind(task.arm.ee_site).xpos[2]
                                      - task.table_height),
                      "force_x": float(net[0]), "force_y": float(net[1]),
                      "force_z": float(net[2]), "force_max": record.force_max,
                      "wiped_fraction": float(task.wiped.mean()),
                      "pad_x": float(pad[0]), "pad_y": float(pad[1])})
    summary = task.episode_summary()
    wiped = float(task.wiped.mean())
    row = {**summary, "trial": trial, "seed": seed, "wiped_fraction": wiped,
           "success": bool(wiped > success_fraction),  # not the meters' fraction
           "safety_stop": bool(summary.get("safety_stops", 0)), "steps": step, "return": total}
    return row, pd.DataFrame(steps)


__all__ = ["SUCCESS_FRACTION", "SimToRealResult", "TABLE_DROP", "TABLE_FRICTION", "TRIALS",
           "protocol"]
