"""Where the wiping agent's CNN update spends its time, primitive by primitive, against this CPU's
matmul peak, and what that allows wiping image training at best, in one run.

    python tests/benchmarks/profile_cnn_primitives.py [--steps 5] [--threads 1 2]

oneDNN reports every primitive it executes and its time (``ONEDNN_VERBOSE=1``, set here before
torch loads). Over ``--steps`` PPO gradient steps of the wiping agent (the step of
``bench_cnn.py``: minibatch 375, forward, backward, clipping, Adam) this sums, per convolution
layer and pass (``forward_training``, ``backward_data``, ``backward_weights``), the time, the
implementation oneDNN chose (``brg_conv_fwd:avx2``, ``jit:avx2``, ...), the FLOPs
(2 per multiply-add: forward and backward-data ``2 N OH OW OC IC KH KW``, the same for the weight
gradient) and the GFLOP/s, beside the best large float32 matmul of the same run. The rest of the
step (the dense layers, ReLUs, the flatten copy, clipping, Adam) is the step's time minus the
convolutions'.

The ceiling: a PPO iteration updates every sample ``epochs`` times (the campaign: 6, in 16
minibatches of 375). With the update's FLOPs per sample (``bench_cnn_peak.py``'s count) at the
measured matmul peak, the update alone allows ``peak / (epochs x FLOP per sample)`` samples/s;
the environment's own time per sample (``--env-ms``, one core; wiping image env-only from
``bench_task_loop.py``) is added on top. Prints both, at 100 % and at 60 % of the peak, and writes
data/benchmarks/cnn_primitives.csv with the code version and the load average (a busy machine
slows every row alike; the ratios are what to read).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import sys
import time
from pathlib import Path

os.environ["ONEDNN_VERBOSE"] = "1"  # before torch loads oneDNN

import pandas as pd  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parent))

SHAPE = re.compile(r"mb(\d+)_ic(\d+)oc(\d+)_ih(\d+)oh(\d+)kh(\d+)\D.*?iw(\d+)ow(\d+)kw(\d+)")


def conv_flops(shape: str) -> tuple[str, float]:
    """``(layer, FLOPs)`` of one pass of the convolution oneDNN's ``shape`` string describes."""
    mb, ic, oc, _, oh, kh, _, ow, kw = (int(g) for g in SHAPE.search(shape).groups())
    return f"{ic}->{oc}, {kh}x{kw}, out {oh}x{ow}", 2.0 * mb * oh * ow * oc * ic * kh * kw


def parse_verbose(text: str) -> list[dict]:
    """The executed convolutions of oneDNN's verbose output: pass, implementation, shape, ms."""
    rows = []
    for line in text.splitlines():
        fields = line.split(",")
        if "exec" not in fields or "convolution" not in fields:
            continue
        at = fields.index("convolution")
        layer, flops = conv_flops(fields[-2])
        rows.append({"layer": layer, "pass": fields[at + 2], "implementation": fields[at + 1],
                     "ms": float(fields[-1]), "gflop": flops / 1e9})
    return rows


def capture_fd1(fn) -> str:
    """Run ``fn`` and return what the process wrote to file descriptor 1 meanwhile (oneDNN
    prints from C, past Python's ``sys.stdout``)."""
    import tempfile
    sys.stdout.flush()
    with tempfile.TemporaryFile(mode="w+") as tmp:
        saved = os.dup(1)
        os.dup2(tmp.fileno(), 1)
        try:
            fn()
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
        tmp.seek(0)
        return tmp.read()


def profile_step(threads: int, minibatch: int, steps: int) -> dict:
    """One thread count: the per-primitive table, the step's ms and GFLOP, the matmul peak."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from bench_cnn import wiping_gradient_step
    from bench_cnn_peak import peak

    torch.set_num_threads(threads)
    built, timing, peaks = {}, {}, {}
    with contextlib.redirect_stdout(io.StringIO()):  # the build and warm-up go unreported
        capture_fd1(lambda: built.update(step=wiping_gradient_step("float32", minibatch)[3]))
        step = built["step"]
        capture_fd1(lambda: [step() for _ in range(2)])  # warm-up: oneDNN picks its kernels
        counter = FlopCounterMode(display=False)
        with counter:
            capture_fd1(step)

    def timed() -> None:
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        timing["seconds"] = (time.perf_counter() - t0) / steps

    rows = parse_verbose(capture_fd1(timed))
    capture_fd1(lambda: peaks.update(peak("float32", 3)))  # its own convolutions unreported
    mm = peaks["peak_matmul_gflops"]
    table = pd.DataFrame(rows).groupby(["layer", "pass", "implementation"], sort=False).agg(
        ms=("ms", "sum"), gflop=("gflop", "sum")).reset_index()
    table[["ms", "gflop"]] /= steps
    step_ms = 1e3 * timing["seconds"]
    table["gflops"] = table["gflop"] / table["ms"] * 1e3
    table["fraction_of_matmul_peak"] = table["gflops"] / mm
    table["share_of_step"] = table["ms"] / step_ms
    return {"table": table, "step_ms": step_ms, "rest_ms": step_ms - table["ms"].sum(),
            "step_gflop": counter.get_total_flops() / 1e9, "peak": mm}


def ceilings(result: dict, minibatch: int, epochs: int, env_ms: float, threads: int) -> dict:
    """Wiping image training samples/s at 100 % and 60 % of the matmul peak (see above)."""
    per_sample = result["step_gflop"] * 1e9 / minibatch
    out = {}
    for p in (100, 60):
        update_ms = 1e3 * epochs * per_sample / (p / 100 * result["peak"] * 1e9)
        out[f"ceiling_update_only_{p}"] = 1e3 / update_ms
        # the environment's core-time per sample, spread over the cores the update uses
        out[f"ceiling_training_{p}"] = 1e3 / (update_ms + env_ms / threads)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--minibatch", type=int, default=375)
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--env-ms", type=float, default=1.5,
                        help="wiping image env step, ms per sample on one core (default: "
                             "%(default)s, bench_task_loop.py's wiping_image compiled rate)")
    parser.add_argument("--out", default=str(ROOT / "data/benchmarks/cnn_primitives.csv"))
    args = parser.parse_args()
    from vicesbook.experiments.provenance import write_stamped_csv
    from vicesbook.rl.ppo import keep_freed_memory

    keep_freed_memory()  # as the learner does for image tasks
    pd.set_option("display.width", 200)
    frames = []
    for threads in args.threads:
        r = profile_step(threads, args.minibatch, args.steps)
        c = ceilings(r, args.minibatch, args.epochs, args.env_ms, threads)
        rate = r["step_gflop"] / r["step_ms"] * 1e3
        print(f"\n{threads} thread(s):\n" + r["table"].round(3).to_string(index=False))
        print(f"step {r['step_ms']:.1f} ms = {rate:.1f} GFLOP/s ({rate / r['peak']:.0%} of the "
              f"{r['peak']:.1f} GFLOP/s matmul peak); convolutions {r['table']['ms'].sum():.1f} "
              f"ms, the rest (dense layers, ReLUs, flatten copy, clipping, Adam) "
              f"{r['rest_ms']:.1f} ms")
        for p in (100, 60):
            print(f"at {p} % of the peak: the update alone allows "
                  f"{c[f'ceiling_update_only_{p}']:.0f} samples/s ({args.epochs} epochs); "
                  f"training, with the env's {args.env_ms} ms per sample, "
                  f"{c[f'ceiling_training_{p}']:.0f} samples/s on {threads} core(s)")
        frames.append(r["table"].assign(
            threads=threads, step_ms=r["step_ms"], step_gflop=r["step_gflop"],
            rest_ms=r["rest_ms"], peak_matmul_gflops=r["peak"], epochs=args.epochs,
            env_ms=args.env_ms, loadavg_1min=os.getloadavg()[0], **c))
    write_stamped_csv(pd.concat(frames, ignore_index=True), args.out,
                      minibatch=args.minibatch, steps=args.steps)


if __name__ == "__main__":
    main()
