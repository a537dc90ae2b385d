"""Sweeps: a failing configuration does not stop the others; finished runs are skipped."""

import pandas as pd

from vicesbook.experiments.sweep import Grid, sweep

TOY_PPO = {"num_envs": 1, "rollout_steps": 100, "epochs": 1, "minibatches": 2}


def test_failing_run_is_reported_and_finished_runs_are_skipped(tmp_path):
    grid = Grid(tasks=["toy"], action_spaces=["vices", "ee_medium"], seeds=[0, 1],
                steps=200, name="t", runs_dir=str(tmp_path / "runs"), ppo=TOY_PPO, workers=0)
    grid_bad = Grid(tasks=["door"], action_spaces=["not_a_space"], seeds=[0], steps=200,
                    name="bad", runs_dir=str(tmp_path / "runs"), ppo=TOY_PPO, workers=0)
    summary = sweep(grid, parallel=2, out_dir=tmp_path, show_progress=False)
    # the toy task ignores the action space name: both of its runs succeed
    assert list(summary["status"]) == ["ok"] * 4
    bad = sweep(grid_bad, out_dir=tmp_path, show_progress=False)
    assert bad["status"].iloc[0] == "failed"
    assert "invalid choice: 'not_a_space'" in bad["error"].iloc[0]
    # a run an older sweep wrote as .../seed<k> (before the campaign's s<k> layout) is found
    run = {"task": "toy", "action_space": "vices", "robot": "panda", "seed": 1}
    grid.run_dir(run).rename(grid.run_dir(run).with_name("seed1"))
    assert grid.run_dir(run).name == "seed1"
    again = sweep(grid, parallel=2, out_dir=tmp_path, show_progress=False)
    assert set(again["status"]) == {"skipped (finished)"}
    table = pd.read_csv(tmp_path / "t.csv")
    assert len(table) == 4 and {"final_return", "code_version", "env_steps"} <= set(table.columns)
    curves = pd.read_csv(tmp_path / "t_curves.csv")
    assert set(curves["seed"]) == {0, 1}


def test_mixed_grid_completes_the_good_runs(tmp_path):
    grid = Grid(tasks=["toy", "dor"], seeds=[0], steps=200, name="mixed",
                runs_dir=str(tmp_path / "runs"), ppo=TOY_PPO, workers=0)
    summary = sweep(grid, out_dir=tmp_path, show_progress=False)
    status = dict(zip(summary["task"], summary["status"]))
    assert status == {"toy": "ok", "dor": "failed"}
    assert "invalid choice: 'dor'" in summary.set_index("task").loc["dor", "error"]


def test_sweep_command_exits_non_zero_when_a_run_failed_and_names_a_bad_config(tmp_path):
    import json
    import subprocess
    import sys

    config = tmp_path / "grid.json"
    config.write_text(json.dumps({"tasks": ["toy", "dor"], "steps": 200, "workers": 0,
                                  "ppo": TOY_PPO, "runs_dir": str(tmp_path / "runs")}))
    run = subprocess.run([sys.executable, "-m", "vicesbook", "sweep", "--config", str(config),
                          "--name", "cli", "--out", str(tmp_path / "tables")],
                         capture_output=True, text=True)
    assert run.returncode == 1, run.stderr
    assert "1 of 2 runs failed" in run.stderr
    table = pd.read_csv(tmp_path / "tables" / "cli.csv")  # --out: the tables go there
    assert list(table["status"]) == ["ok", "failed"]
    config.write_text("{not json")
    bad = subprocess.run([sys.executable, "-m", "vicesbook", "sweep", "--config", str(config)],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and str(config) in bad.stderr and "not valid JSON" in bad.stderr


def test_ray_backend_on_a_local_instance(tmp_path):
    import ray

    grid = Grid(tasks=["toy"], seeds=[0, 1], steps=200, name="ray", ppo=TOY_PPO, workers=0,
                runs_dir=str(tmp_path / "runs"))
    try:
        summary = sweep(grid, backend="ray", out_dir=tmp_path, show_progress=False)
    finally:
        ray.shutdown()
    assert list(summary["status"]) == ["ok", "ok"]
    local = sweep(Grid(tasks=["toy"], seeds=[0, 1], steps=200, name="local", ppo=TOY_PPO,
                       workers=0, runs_dir=str(tmp_path / "runs_local")),
                  out_dir=tmp_path, show_progress=False)
    # the same runs on either backend: the same numbers
    pd.testing.assert_series_equal(summary["final_return"], local["final_return"])
