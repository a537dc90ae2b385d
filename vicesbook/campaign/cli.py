"""``python -m vicesbook campaign ...``: the command line of the campaign (``add_arguments``
adds it to the ``vicesbook`` parser, ``main`` runs it).

The statistics (findings, report, tables; they load ``scipy.stats``) are imported by the
actions that need them only, so that an item's own process (``campaign item``, one per work
item) starts without them.
"""

from __future__ import annotations

from vicesbook.campaign.execute import execute_item
from vicesbook.campaign.plan import load_plan, work_items
from vicesbook.campaign.scheduler import run_campaign
from vicesbook.campaign.status import format_status, status_table
from vicesbook.experiments.provenance import code_version


def require_committed_code(allow_dirty: bool = False) -> str:
    """The code version runs will record; a ValueError if the checkout has uncommitted code
    changes (``+dirty``) and ``allow_dirty`` is off: no commit could reproduce such runs."""
    version = code_version()
    if version.endswith("+dirty") and not allow_dirty:
        raise ValueError(f"campaign run: the vicesbook checkout has uncommitted code changes "
                         f"(code version {version}), so no commit could reproduce the runs; "
                         f"commit them first, or pass --allow-dirty to record {version}")
    return version


def _print_tables(plan) -> None:
    """``campaign tables``: regenerate every table and print where each went."""
    from vicesbook.campaign.regenerate import regenerate_tables
    for name, path in regenerate_tables(plan).items():
        print(f"{name}: {path}")


def add_arguments(sub) -> None:
    c = sub.add_parser("campaign",
                       help="the reproduction campaign: plan | status | run | tables | findings")
    c.add_argument("action", choices=["plan", "status", "run", "tables", "findings", "item",
                                      "reanalyse", "sim-to-real", "diagnose"],
                   help="reanalyse: the evaluation-only re-analyses of tranche 1 (see "
                        "vicesbook.campaign.reanalysis), then the tables; diagnose: the "
                        "registered parking diagnostic of the lineage path-following runs (see "
                        "vicesbook.campaign.parking), then the tables; run does it too, after "
                        "its items and before the tables")
    c.add_argument("item", nargs="?", help="(item) the work item id")
    c.add_argument("--plan", default=None, help="plan file (default data/campaign/plan.toml)")
    c.add_argument("--root", default=None, help="results folder (default: the plan's folder)")
    c.add_argument("--hours", type=float, default=None, help="(run) time budget")
    c.add_argument("--parallel", type=int, default=1, help="(run) items at once")
    c.add_argument("--backend", choices=["local", "ray"], default="local")
    c.add_argument("--ray-address", default=None,
                   help="(run, ray) the cluster's address, e.g. 10.0.0.5:6379 (default: a "
                        "local instance)")
    c.add_argument("--ray-prefer", default=None, metavar="RESOURCE",
                   help="(run, ray) place items on alive nodes with this custom resource while "
                        "they have room")
    c.add_argument("--snapshot-seconds", type=float, default=None,
                   help="(run, ray) how often a running item sends its new files to this "
                        "machine (default 30)")
    c.add_argument("--retry-failed", action="store_true", help="(run) retry failed items")
    c.add_argument("--allow-dirty", action="store_true",
                   help="(run) run on uncommitted code changes (recorded as <commit>+dirty)")
    c.add_argument("--deadline", type=float, default=None, help="(item) time.time() deadline")
    c.add_argument("--preset", default="paper_text", choices=["paper_text", "lineage"],
                   help="(sim-to-real) whose best wiping vices policy runs claim 11's protocol")


def main(args) -> int:
    plan = load_plan(args.plan, args.root)
    if args.action == "plan":
        for k, it in enumerate(work_items(plan)):
            extra = (f"{it.steps:,} steps, profile {it.profile}, options {it.task_options}"
                     if it.kind != "eval" else f"on {it.robot}")
            print(f"{k:4d}  {it.kind:8s} {it.id:45s} {extra}")
        return 0
    if args.action == "status":
        print(format_status(status_table(plan), args.parallel,
                            plan.data.get("order", {}).get("evaluations_first", True)))
        return 0
    if args.action == "tables":
        _print_tables(plan)
        return 0
    if args.action == "findings":
        from vicesbook.campaign.findings import _Data, ablation, findings
        from vicesbook.campaign.report import findings_report, later_sections
        from vicesbook.campaign.sensitivity import claims_left
        to_come = claims_left(plan)  # before the runs are read (None: no compared columns)
        data = _Data(plan)
        claims, values = findings(plan, data)
        print(findings_report(plan, claims, values, ablation(plan, data),
                              later_sections(plan, data, claims, to_come)[0]), end="")
        return 0
    if args.action == "reanalyse":
        from vicesbook.campaign.reanalysis import run_sawyer_variants
        print(f"re-analysis: {run_sawyer_variants(plan)} Sawyer wiping evaluations run")
        _print_tables(plan)
        return 0
    if args.action == "diagnose":
        from vicesbook.campaign.parking import run_parking
        print(f"parking diagnostic: {run_parking(plan)} run(s) diagnosed")
        _print_tables(plan)
        return 0
    if args.action == "sim-to-real":
        from vicesbook.campaign.sim_to_real import stop_rule_lines, stop_rule_study
        stop_rule_study(plan, args.preset)
        print("\n".join(stop_rule_lines(plan)))
        return 0
    if args.action == "item":
        if not args.item:
            raise ValueError("campaign item needs the work item id")
        print(f"{args.item}: {execute_item(plan, args.item, args.deadline)}")
        return 0
    return _run(plan, args)


def _run(plan, args) -> int:
    """``campaign run``: the items until the deadline, the registered parking diagnostic of
    every evaluated run not diagnosed yet (after the deadline; a failure of it is printed and
    leaves the tables to be written), then the tables and the status."""
    if args.hours is None:
        raise ValueError("campaign run needs --hours")
    require_committed_code(args.allow_dirty)
    table = run_campaign(args.hours, args.parallel, args.backend, plan, args.retry_failed,
                         args.ray_address, ray_prefer=args.ray_prefer,
                         snapshot_seconds=args.snapshot_seconds)
    from vicesbook.campaign.parking import parking_spec, run_parking
    from vicesbook.campaign.regenerate import regenerate_tables
    if parking_spec(plan):
        try:
            print(f"parking diagnostic: {run_parking(plan)} run(s) diagnosed")
        except Exception as error:  # the tables come first: `campaign diagnose` retries it
            print(f"parking diagnostic failed ({type(error).__name__}: {error}); the tables "
                  f"are written without it; rerun it with `campaign diagnose`")
    regenerate_tables(plan)  # run, then tables
    print(format_status(table, args.parallel,
                        plan.data.get("order", {}).get("evaluations_first", True)))
    return 0
