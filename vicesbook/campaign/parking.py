"""Where the lineage path-following policies stop: the parking diagnostic (plan
``[tranche2.diagnostics.path_parking]``, the sixth registration).

Under the lineage settings most path-following policies pass no via-point. On seeds 0-1 each
such policy (joint_torque aside) parked for the whole episode 5.5-6.3 cm from the first via-point,
just outside the 5 cm sphere that a step must end in to score it. The registration names the
mechanism and judges it only on seeds 2-4, which had not started when it was committed:

* :func:`hit_trade`: the arithmetic of scoring the first via-point from where a policy parks,
  under a preset's reward: the dense term per step there, the dense term per step once the
  target has moved on to the second via-point (from the first one's centre), the loss per step
  and how many steps of it the hit bonus repays, net of the dense term the scoring step gives up
  (lineage pays the bonus instead of the dense term on that step). Lineage: 21.95 -> 7.15 per
  step, a net bonus of 77.3 repaid in 5.2 steps; paper_text: 0.048 -> 0.020, a bonus of 10
  repaid in 362 steps.
* :func:`parking_episodes`: a checkpoint's deterministic episodes on its own task, per episode the
  via-points passed, the closest approach to the next via-point and the parking distance (the
  median distance to the next unpassed via-point over the last ``last_steps`` control steps).
* :func:`run_parking` (``campaign diagnose``, and ``campaign run`` after its items):
  :func:`parking_episodes` for every finished and evaluated run of the registered phase and
  task, written as ``parking_<robot>.csv`` in the run's folder (resumable: a run already
  written is skipped).
* :func:`parking_table`, :func:`parking_outcome`, :func:`report_lines`: per run, the registered
  statistic and whether the rule counts it; the rule's outcome on the judged seeds; the section
  of ``findings.md``.

The causal test is arm C's ``sens_path_reward`` (paper_text with the lineage reward terms): this
diagnostic is the behaviour that test should explain, not a verdict of its own.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from vicesbook.campaign.plan import Plan, training_items
from vicesbook.experiments.rundir import read_evaluation

SPEC_KEY = "path_parking"
COLUMNS = ("run", "action_space", "seed", "role", "eval_success", "episodes", "n_hit",
           "d_min_m", "d_park_m", "return_per_step", "failing", "excluded", "counted", "in_band")


def parking_spec(plan: Plan) -> dict | None:
    """The plan's ``[tranche2.diagnostics.path_parking]`` table, or None."""
    spec = plan.data.get("tranche2", {}).get("diagnostics", {}).get(SPEC_KEY)
    return dict(spec) if spec else None


def parking_path(run_dir: Path, robot: str = "panda") -> Path:
    return Path(run_dir) / f"parking_{robot}.csv"


def hit_trade(settings="lineage", distance: float = 0.055) -> dict:
    """Scoring the first via-point from ``distance`` (m) under ``settings`` (a preset name, a
    :class:`~vicesbook.tasks.settings.PathSettings` or its dict): the dense term per step before
    (at ``distance`` from the first via-point) and after the hit (at the first via-point's
    centre, whose target is now the second, ``gap_m`` = 0.2 m away; a hit at the sphere's edge
    on the near side leaves 0.18 m and a little more per step), the loss per step, the hit
    bonus, ``net_bonus`` (the bonus less the dense term the scoring step gives up, at the
    sphere's edge: under ``tanh`` the step of a hit earns the bonus instead of the dense term),
    and the steps of that loss the net bonus repays (``repaid_in_steps``; NaN where scoring
    loses nothing per step)."""
    from vicesbook.tasks.path_following import HIT_RADIUS, VIA_OFFSETS, dense_reward
    from vicesbook.tasks.settings import resolve_settings
    st = resolve_settings("path_following", settings)
    gap = float(np.linalg.norm(VIA_OFFSETS[1] - VIA_OFFSETS[0]))
    before, after = float(dense_reward(st, distance)), float(dense_reward(st, gap))
    loss = before - after
    net = st.hit_bonus - (float(dense_reward(st, HIT_RADIUS)) if st.dense == "tanh" else 0.0)
    return {"settings": st.name, "distance_m": float(distance), "gap_m": gap,
            "dense_before": before, "dense_after": after, "loss_per_step": loss,
            "hit_bonus": float(st.hit_bonus), "net_bonus": net,
            "repaid_in_steps": net / loss if loss > 0 else math.nan}


def parking_episodes(checkpoint: str | Path, episodes: int = 3, seed: int = 10_000,
                     last_steps: int = 512, robot: str | None = None) -> pd.DataFrame:
    """``episodes`` deterministic episodes of a path-following checkpoint (starts ``seed``,
    ``seed + 1``, ...: the [transfer] evaluation's first starts), one row each: via-points
    passed, success, return and return per step, the closest the tool came to the next unpassed
    via-point (``d_min_m``; 0 once all four are passed) and ``d_park_m``, the median of that
    distance over the episode's last ``last_steps`` control steps (0 once all four are passed:
    a run that fails on average but completes some of its episodes can park at 0, against the
    prediction)."""
    from vicesbook.experiments.evaluate import load_run_policy
    from vicesbook.rl.workers import EnvSpec
    if episodes < 1 or last_steps < 1:
        raise ValueError(f"episodes and last_steps must be >= 1, got {episodes} and {last_steps}")
    policy, spec = load_run_policy(checkpoint, "run the parking diagnostic on", "path_following")
    spec["robot"] = robot or spec["robot"]
    env_spec = EnvSpec(**spec)
    rows = []
    for episode in range(episodes):
        env = env_spec.make(seed=seed + episode)
        ts = env.reset()
        distances, total = [], 0.0
        while not ts.last():
            ts = env.step(policy(ts.observation))
            total += ts.reward
            distances.append(env.task.distance_to_next(env.physics))
        d = np.asarray(distances)
        rows.append({"episode": episode, "seed": seed + episode, "robot": env_spec.robot,
                     "steps": len(d), "n_hit": int(env.task.n_hit),
                     "success": env.task.n_hit / len(env.task.via_points), "return": total,
                     "return_per_step": total / len(d), "d_min_m": float(d.min()),
                     "d_park_m": float(np.median(d[-last_steps:]))})
        env.close()
    return pd.DataFrame(rows)


def _runs(plan: Plan, spec: dict):
    """The registered phase and task's training items, with their run folders."""
    return [it for it in training_items(plan)
            if it.phase == spec["phase"] and it.task == spec["task"]]


def _evaluated(plan: Plan, item, robot: str) -> bool:
    run = item.run_dir(plan)
    return (run / "done.json").exists() and (run / f"eval_{robot}.csv").exists()


def run_parking(plan: Plan, show_progress: bool = True) -> int:
    """:func:`parking_episodes` for every finished and evaluated run of the registered phase
    and task that has no ``parking_<robot>.csv`` yet; returns how many it ran."""
    from tqdm.auto import tqdm

    from vicesbook.experiments.provenance import write_stamped_csv
    spec = parking_spec(plan)
    if spec is None:
        raise ValueError("the plan has no [tranche2.diagnostics.path_parking] table")
    robot = spec.get("robot", "panda")
    todo = [it for it in _runs(plan, spec) if _evaluated(plan, it, robot)
            and not parking_path(it.run_dir(plan), robot).exists()]
    for item in tqdm(todo, desc="parking diagnostic", disable=not show_progress):
        table = parking_episodes(item.run_dir(plan) / "checkpoint.pt",
                                 episodes=int(spec["episodes"]), seed=int(spec["seed"]),
                                 last_steps=int(spec["last_steps"]), robot=robot)
        table.insert(0, "run", item.run_id)
        write_stamped_csv(table, parking_path(item.run_dir(plan), robot),
                          plan_digest=plan.digest, last_steps=int(spec["last_steps"]))
    return len(todo)


def parking_table(plan: Plan) -> pd.DataFrame:
    """One row per finished and evaluated run of the registered phase and task: its role
    (``formed on``: the seeds the mechanism was stated from; ``judged``; ``other``), its
    [transfer] evaluation's mean success on the registered robot, and, once ``campaign
    diagnose`` has run it (else NaN), the registered statistic ``d_park_m`` (the median over
    episodes), the median via-points passed, the closest approach and the return per step;
    ``failing`` (evaluation success < 1), ``excluded`` (an excluded space), ``counted`` (judged,
    failing, not excluded, diagnosed) and ``in_band`` (``band_m`` half open: low <= d < high;
    False where not diagnosed)."""
    spec = parking_spec(plan)
    if spec is None:
        return pd.DataFrame(columns=list(COLUMNS))
    robot = spec.get("robot", "panda")
    formed, judged = set(spec["formed_on_seeds"]), set(spec["judged_seeds"])
    rows = []
    for item in _runs(plan, spec):
        if not _evaluated(plan, item, robot):
            continue
        run = item.run_dir(plan)
        success = float(read_evaluation(run / f"eval_{robot}.csv")["success"].mean())
        role = "formed on" if item.seed in formed else "judged" if item.seed in judged else "other"
        row = {"run": item.run_id, "action_space": item.action_space, "seed": item.seed,
               "role": role, "eval_success": success, "episodes": 0, "n_hit": math.nan,
               "d_min_m": math.nan, "d_park_m": math.nan, "return_per_step": math.nan}
        path = parking_path(run, robot)
        if path.exists():
            ep = pd.read_csv(path)
            row.update(episodes=len(ep), n_hit=float(ep["n_hit"].median()),
                       d_min_m=float(ep["d_min_m"].min()), d_park_m=float(ep["d_park_m"].median()),
                       return_per_step=float(ep["return_per_step"].mean()))
        rows.append(row)
    return classify(spec, pd.DataFrame(rows, columns=list(COLUMNS[:10])))


def classify(spec: dict, rows: pd.DataFrame) -> pd.DataFrame:
    """``rows`` (the first ten :data:`COLUMNS`) with the rule's columns: ``failing``,
    ``excluded``, ``counted`` and ``in_band`` (see :func:`parking_table`)."""
    low, high = (float(x) for x in spec["band_m"])
    out = rows.copy()
    out["failing"] = out["eval_success"] < 1.0
    out["excluded"] = out["action_space"].isin(spec.get("exclude_spaces", []))
    out["counted"] = ((out["role"] == "judged") & out["failing"] & ~out["excluded"]
                      & (out["episodes"] > 0))
    d = out["d_park_m"].astype(float)
    out["in_band"] = (d >= low) & (d < high)  # NaN compares False
    return out[list(COLUMNS)]


def parking_outcome(spec: dict, table: pd.DataFrame, complete: bool) -> tuple[str, str]:
    """The registered rule on ``table`` (:func:`parking_table`): ``holds``, ``does not hold`` or
    ``too few failing runs``, with the counts; ``complete``: every run of the judged seeds is
    finished, evaluated and diagnosed (otherwise the outcome reads "so far")."""
    counted = table[table["counted"].astype(bool)] if not table.empty else table
    n = len(counted)
    k = int(counted["in_band"].astype(bool).sum()) if n else 0
    low, high = (100 * float(x) for x in spec["band_m"])
    counts = (f"{k} of {n} judged failing runs park within {low:g}-{high:g} cm of their next "
              f"via-point (rule: at least {float(spec['at_least']):.0%}, with at least "
              f"{int(spec['min_runs'])} runs)")
    if n < int(spec["min_runs"]):
        outcome = "too few failing runs"
    else:
        outcome = "holds" if k / n >= float(spec["at_least"]) else "does not hold"
    return outcome, counts + ("" if complete else "; so far: the judged seeds are not all in")


def judged_complete(plan: Plan, spec: dict, table: pd.DataFrame) -> bool:
    """Every run of the judged seeds finished, evaluated and diagnosed."""
    judged = [it for it in _runs(plan, spec) if it.seed in set(spec["judged_seeds"])]
    done = set(table.loc[table["episodes"] > 0, "run"])
    return bool(judged) and all(it.run_id in done for it in judged)


def report_lines(plan: Plan, table: pd.DataFrame) -> list[str]:
    """``findings.md``'s section: the prediction, the hit trade under both presets, the parking
    distance per space and seed, and the rule's outcome on the judged seeds."""
    spec = parking_spec(plan)
    if spec is None:
        return []
    lines = ["", "## Why lineage path following fails: where the policies park (plan "
             "`[tranche2.diagnostics.path_parking]`)", "",
             f"Prediction (sixth registration, stated from seeds "
             f"{', '.join(map(str, spec['formed_on_seeds']))} and judged only on seeds "
             f"{', '.join(map(str, spec['judged_seeds']))}): {spec['prediction']}. Claims "
             f"{', '.join(map(str, spec['claims']))}. A mechanism, not a verdict: the causal "
             f"test is arm C's `sens_path_reward`.", "",
             "The trade at the first via-point, from 5.5 cm (the dense term per step before "
             "and after scoring it, from the point's centre; the hit bonus net of the dense "
             "term the scoring step gives up; the steps of that loss it repays):", "",
             "| settings | dense at 5.5 cm | dense after the hit (0.2 m to the next) | loss per "
             "step | hit bonus (net) | repaid in |", "|---|---|---|---|---|---|"]
    for name in ("paper_text", "lineage"):
        t = hit_trade(name, 0.055)
        lines.append(f"| {name} | {t['dense_before']:.3g} | {t['dense_after']:.3g} | "
                     f"{t['loss_per_step']:.3g} | {t['hit_bonus']:g} ({t['net_bonus']:.3g}) | "
                     f"{t['repaid_in_steps']:.3g} steps |")
    lines.append("")
    if table.empty:
        return lines + ["No finished and evaluated run of the registered phase yet."]
    missing = int((table["episodes"] == 0).sum())
    lines += [f"Parking distance (cm: the median over {spec['episodes']} deterministic "
              f"{spec.get('robot', 'panda')} episodes of the median distance to the next "
              f"unpassed via-point over the last {spec['last_steps']} steps; via-points passed "
              f"in brackets; * formed on, + neither formed on nor judged, the rest judged; "
              f"excluded: "
              f"{', '.join(spec.get('exclude_spaces', [])) or 'none'}):", "",
              "| space | " + " | ".join(f"s{s}" for s in sorted(table["seed"].unique())) + " |",
              "|---" * (1 + table["seed"].nunique()) + "|"]
    seeds = sorted(table["seed"].unique())
    for space, g in table.groupby("action_space", sort=False):
        cells = []
        for s in seeds:
            r = g[g["seed"] == s]
            if r.empty or r["episodes"].iloc[0] == 0:
                cells.append("-" if r.empty else "not diagnosed")
                continue
            r = r.iloc[0]
            cells.append(f"{100 * r['d_park_m']:.1f} ({r['n_hit']:g})"
                         + {"formed on": "*", "other": "+"}.get(r["role"], ""))
        lines.append(f"| {space} | " + " | ".join(cells) + " |")
    outcome, counts = parking_outcome(spec, table, judged_complete(plan, spec, table))
    lines += ["", f"Outcome on the judged seeds: **{outcome}**: {counts}."]
    if missing:
        lines.append(f"{missing} finished run(s) not diagnosed yet: "
                     f"`python -m vicesbook campaign diagnose`.")
    return lines
