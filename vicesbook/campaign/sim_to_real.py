"""Claim 11 on the campaign's plan: the sim-to-real protocol on each preset's best wiping policy.

``[tranche2.sim_to_real]`` in ``plan.toml`` registers the study: the 10-trial protocol
(:func:`vicesbook.experiments.sim_to_real.protocol`) on ``panda_real`` with the best finished
wiping ``vices`` run of a task-settings preset, once per registered safety-stop rule. The
command is ``python -m vicesbook campaign sim-to-real --preset paper_text|lineage``; its table
goes to ``<campaign>/sim_to_real/<preset>.csv`` and its lines into ``findings.md``.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from vicesbook.experiments.sim_to_real import protocol

# which phase holds each preset's runs
PRESET_PHASES = {"paper_text": "phase1", "lineage": "lineage_phase1"}


def best_wiping_run(plan, preset: str) -> Path | None:
    """The finished wiping ``vices`` run of ``preset`` whose deterministic Panda evaluation
    wiped the most (the plan's choice of policy for claim 11), or None."""
    if preset not in PRESET_PHASES:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESET_PHASES)}")
    best, best_value = None, -1.0
    for run in sorted((plan.runs_dir / PRESET_PHASES[preset] / "wiping" / "vices").glob("s*")):
        ev = run / "eval_panda.csv"
        if (run / "done.json").exists() and ev.exists():
            value = float(pd.read_csv(ev)["success"].mean())
            if value > best_value:
                best, best_value = run, value
    return best


def stop_rule_study(plan, preset: str = "paper_text", time_limit: float | None = None
                    ) -> pd.DataFrame:
    """Claim 11 as registered: the 10-trial protocol on ``preset``'s best wiping vices policy
    under each of the plan's stop rules; written to ``<plan root>/sim_to_real/<preset>.csv``
    with the plan digest and code version. ``time_limit``: shorter trials (tests only)."""
    from vicesbook.experiments.provenance import write_stamped_csv

    spec = plan.data.get("tranche2", {}).get("sim_to_real")
    if not spec:
        raise ValueError("the plan has no [tranche2.sim_to_real] table")
    run = best_wiping_run(plan, preset)
    if run is None:
        raise ValueError(f"no finished and evaluated wiping vices run under {preset!r} "
                         f"({plan.runs_dir / PRESET_PHASES[preset] / 'wiping' / 'vices'})")
    seed = int(run.name[1:])
    parts = []
    for rule in spec["stop_rules"]:
        result = protocol(run / "checkpoint.pt", trials=int(spec["trials"]),
                          seed=int(spec["seed"]), robot=spec.get("robot", "panda_real"),
                          success_fraction=float(spec["success_fraction"]),
                          time_limit=time_limit, stop_window=float(rule["window_s"]))
        parts.append(result.trials.assign(
            preset=preset, stop_rule=rule["name"], window_s=float(rule["window_s"]),
            run=run.relative_to(plan.runs_dir).as_posix(), train_seed=seed,
            # tranche 1's policy: its sample-rule result was seen when the rule was written
            post_hoc=preset == "paper_text" and seed in plan.seeds))
    table = pd.concat(parts, ignore_index=True)
    write_stamped_csv(table, plan.root / "sim_to_real" / f"{preset}.csv",
                      plan_digest=plan.digest, time_limit=time_limit)
    return table


def stop_rule_lines(plan) -> list[str]:
    """``findings.md``'s claim-11 section from the study's tables (none yet: one line)."""
    spec = plan.data.get("tranche2", {}).get("sim_to_real")
    if not spec:
        return []
    lines = ["", "## Claim 11: sim-to-real proxy, two safety-stop rules (plan "
             "`[tranche2.sim_to_real]`)", "", f"Paper: {spec['paper']}. Rule: {spec['rule']} "
             f"(primary stop rule: {spec['primary']}).", ""]
    for preset in PRESET_PHASES:
        path = plan.root / "sim_to_real" / f"{preset}.csv"
        if not path.exists():
            phase_dir = f"{PRESET_PHASES[preset]}/wiping/vices"
            lines.append(f"- {preset}: not run yet" + (
                f": no finished and evaluated wiping vices run ({phase_dir}) to run it on"
                if best_wiping_run(plan, preset) is None else
                f" (`python -m vicesbook campaign sim-to-real --preset {preset}`)"))
            continue
        t = pd.read_csv(path)
        for rule, g in t.groupby("stop_rule", sort=False):
            wins, n = int(g["success"].sum()), len(g)
            stops = g[g["safety_stop"]]
            peak = (f"; stopped trials peaked at {stops['force_max'].min():.1f}-"
                    f"{stops['force_max'].max():.1f} N within {int(stops['steps'].min())}-"
                    f"{int(stops['steps'].max())} steps" if len(stops) else "")
            verdict = ""
            if rule == spec["primary"]:
                ok = wins >= int(spec["min_successes"])
                verdict = (" -> " + ("consistent with the paper" if ok else "not reproduced")
                           + (" (post hoc: this policy's sample-rule result was seen before the "
                              "rule was written)" if bool(g["post_hoc"].iloc[0]) else ""))
            lines.append(f"- {preset}, {g['run'].iloc[0]}, stop rule {rule} "
                         f"({1000 * g['window_s'].iloc[0]:.0f} ms): {wins}/{n} trials wiped more "
                         f"than {spec['success_fraction']:.0%}, {len(stops)} safety stops{peak}; "
                         f"mean wiped {g['wiped_fraction'].mean():.2f}{verdict}")
    return lines
