"""The campaign on a real two-node Ray cluster whose nodes share no run directory
(vicesbook.campaign.cluster): results reach the driver's data root, and an item whose node
dies mid-run resumes from its last checkpoint on the other node, with the metrics of an
uninterrupted run."""

from __future__ import annotations

import io
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest

from vicesbook.campaign.cluster import pack, scan, unpack
from vicesbook.experiments.rundir import load_checkpoint
from vicesbook.experiments.train import train

from test_campaign import TOY_BODY, WALL_CLOCK, _plan

RAY = [sys.executable, "-m", "ray.scripts.scripts"]


def test_pack_and_unpack_move_a_run_directory_whole_and_refuse_escapes(tmp_path):
    src = tmp_path / "a"
    (src / "runs" / "r").mkdir(parents=True)
    (src / "runs" / "r" / "metrics.csv").write_text("x\n1\n")
    (src / "runs" / "r" / "done.json").write_text("{}")
    (src / "runs" / "r" / "checkpoint.pt.tmp").write_text("half")  # never shipped
    (src / "runs" / "r" / ".lock").write_text("")
    files = scan(src, ["runs/r", "runs/missing"])
    assert sorted(files) == ["runs/r/done.json", "runs/r/metrics.csv"]
    written = unpack(pack(src, files), tmp_path / "b")
    assert written[-1] == "runs/r/done.json"  # the finished-marker last
    assert (tmp_path / "b" / "runs" / "r" / "metrics.csv").read_text() == "x\n1\n"
    assert not list((tmp_path / "b").rglob("*.part"))
    import tarfile
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo("../outside.txt")
        info.size = 1
        tar.addfile(info, io.BytesIO(b"x"))
    with pytest.raises(ValueError, match="outside"):
        unpack(buf.getvalue(), tmp_path / "b")
    assert not (tmp_path / "outside.txt").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _raylet_pids(marker: str) -> list[int]:
    """Pids of the raylets whose command line names ``marker`` (a custom resource)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="ignore")
        except OSError:
            continue
        if "raylet" in cmd.split(" ")[0] and marker in cmd:
            pids.append(int(proc.name))
    return pids


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the raylet's pid in /proc")
def test_a_two_node_cluster_without_a_shared_disk_survives_a_node_kill(tmp_path):
    pytest.importorskip("ray")
    steps = 12_000  # 120 iterations of 100 toy steps
    plan = _plan(tmp_path / "driver", TOY_BODY.format(steps=steps), seeds="[0]")
    run_dir = plan.runs_dir / "phase1" / "toy" / "vices" / "s0"
    temp = tempfile.mkdtemp(prefix="vbray")  # short: Ray's socket paths live under it
    port = _free_port()
    scratch = {n: tmp_path / f"scratch_{n}" for n in ("head", "node2")}
    # a node's death is noticed within ~2 s instead of the default ~30 s
    fast = {"RAY_health_check_period_ms": "500", "RAY_health_check_failure_threshold": "3",
            "RAY_health_check_initial_delay_ms": "500"}
    # Ray >= 2.59 starts a head with token authentication when it finds a token (and some
    # hosts turn it on for every `ray start --head`): one token, in every process's
    # environment, as a real cluster's nodes and driver share it
    auth = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    base = {**os.environ, **fast, **auth, "RAY_USAGE_STATS_ENABLED": "0"}
    common = ["--num-cpus", "1", "--disable-usage-stats"]
    out = tmp_path / "driver.out"
    driver = None
    try:
        subprocess.run(RAY + ["start", "--head", "--port", str(port), "--temp-dir", temp,
                              "--include-dashboard", "false", *common], check=True,
                       env={**base, "VICESBOOK_SCRATCH": str(scratch["head"])},
                       capture_output=True, timeout=180)
        subprocess.run(RAY + ["start", "--address", f"127.0.0.1:{port}", "--resources",
                              '{"vb_node2": 1}', *common], check=True,
                       env={**base, "VICESBOOK_SCRATCH": str(scratch["node2"])},
                       capture_output=True, timeout=180)
        with open(out, "w") as stdout:
            driver = subprocess.Popen(
                [sys.executable, "-m", "vicesbook", "campaign", "run", "--hours", "0.5",
                 "--backend", "ray", "--ray-address", f"127.0.0.1:{port}", "--ray-prefer",
                 "vb_node2", "--snapshot-seconds", "1", "--plan", str(plan.path),
                 "--allow-dirty"], stdout=stdout, stderr=subprocess.STDOUT, env=base,
                cwd=tmp_path)  # not the checkout: the items must import the shipped code
        # wait until the driver holds a checkpoint that node 2 sent, mid-run
        start = time.time()
        while True:
            assert driver.poll() is None, out.read_text()[-3000:]
            # 900 s: on a loaded 2-core host Ray took 6 min to start the item
            assert time.time() - start < 900, out.read_text()[-3000:]
            if (run_dir / "metrics.csv").exists() and \
                    10 <= len(pd.read_csv(run_dir / "metrics.csv")) < 100:
                break
            time.sleep(0.5)
        assert not (run_dir / "done.json").exists()
        killed_at = load_checkpoint(run_dir / "checkpoint.pt")["learner"]["iteration_done"]
        pids = _raylet_pids("vb_node2")
        assert len(pids) == 1, pids
        os.kill(pids[0], signal.SIGKILL)
        # the driver's own --hours 0.5 (30 min) bounds it; under a training campaign's load the
        # resumed run took 1,013 s after the kill (idle: ~60 s), and once its 18 min deadline
        # came before the evaluation (a test of 1,121 s in all)
        driver.wait(timeout=1900)
        log = out.read_text()
        assert driver.returncode == 0, log[-3000:]
    finally:
        if driver is not None and driver.poll() is None:
            driver.kill()
        subprocess.run(RAY + ["stop", "--force"], env=base, capture_output=True, timeout=120)
    lines = [ln.strip() for ln in log.replace("\r", "\n").splitlines()]
    where = [ln for ln in lines if ln.startswith("phase1/toy/vices/s0 on node")]
    assert len(where) == 2, lines
    assert str(scratch["node2"]) in where[0] and str(scratch["head"]) in where[1]
    assert "/vicesbook" in where[0] and str(Path.cwd()) not in where[0].split("code ")[-1]
    assert any(ln.startswith("lost     phase1/toy/vices/s0") for ln in lines), lines
    # the driver's copy: complete, resumed from the checkpoint node 2 sent, equal to one run
    assert (run_dir / "done.json").exists() and (run_dir / "eval_panda.csv").exists()
    assert len(pd.read_csv(run_dir / "eval_panda.csv")) == 2
    assert 10 <= killed_at < 120
    resumed = pd.read_csv(run_dir / "metrics.csv")
    train("toy", steps=steps, out=tmp_path / "full", workers=0, show_progress=False,
          ppo_options={"num_envs": 1, "rollout_steps": 100, "epochs": 1, "minibatches": 2,
                       "norm_reward": False})  # the plan's PPO settings
    full = pd.read_csv(tmp_path / "full" / "metrics.csv")
    pd.testing.assert_frame_equal(resumed.drop(columns=WALL_CLOCK),
                                  full.drop(columns=WALL_CLOCK))
    assert not list(scratch["head"].glob("vicesbook-item-*"))  # the head's scratch cleaned
    assert not list(run_dir.rglob("*.part"))
