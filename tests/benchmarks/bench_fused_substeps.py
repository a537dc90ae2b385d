"""Prototype of the compiled control step (issue 10), measured beside today's loop in one run.

    python tests/benchmarks/bench_fused_substeps.py [--robot panda] [--steps 300] [--repeats 3]

An :class:`~vicesbook.control.loop.ArmController` in free space (vices, paper profile, compiled
law) applies the same random actions three ways:

* ``python``: today's loop, ``ArmController.step``: per 2 ms substep, ``mj_step1``, the state
  read, the law and ``mj_step2`` from Python;
* ``fused``: substep 0 as today (the plan needs a state), substeps 1..24 in one numba call that
  calls ``libmujoco`` through ctypes (``mj_step1``, ``mj_jacSite``, ``mj_solveM``, ``mj_fullM``,
  ``mju_mat2Quat``, ``mj_step2``) on ``MjModel._address`` / ``MjData._address`` and runs the
  compiled law (:func:`vicesbook.control.compiled.ee_impedance_torque`) in between;
* ``raw``: ``mj_step`` x 25 of the same model, no control.

It prints control steps/s, the ratios and the largest qpos difference between ``python`` and
``fused`` after the run, and writes data/benchmarks/fused_substeps.csv with the code version.
Not used by the tasks yet: their per-substep meters (contact forces, wiping windows, the
panda_real safety stop) still run in Python, and would have to move into the compiled step too.
"""
from __future__ import annotations

import argparse
import ctypes
import glob
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numba
import numpy as np
import pandas as pd

from vicesbook.control import compiled
from vicesbook.control.loop import free_space_controller
from vicesbook.experiments.provenance import write_stamped_csv

ROOT = Path(__file__).resolve().parents[2]
_LIB = ctypes.CDLL(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*"))[0])
_P, _I = ctypes.c_void_p, ctypes.c_int


def _cfunc(name: str, args: list):
    """A libmujoco function (void result) that numba's nopython code can call."""
    f = getattr(_LIB, name)
    f.argtypes, f.restype = args, None
    return f


step1, step2 = _cfunc("mj_step1", [_P, _P]), _cfunc("mj_step2", [_P, _P])
jac_site = _cfunc("mj_jacSite", [_P, _P, _P, _P, _I])
solve_m = _cfunc("mj_solveM", [_P, _P, _P, _P, _I])
full_m = _cfunc("mj_fullM", [_P, _P, _P])
mat2quat = _cfunc("mju_mat2Quat", [_P, _P])


@numba.njit
def substeps(mp, dp, k0, k1, qpos, qvel, bias_all, site_xpos, site_xmat, ctrl, c0, site, qs, ds, n,
             jac, minv_jt, mass, quat, pos_s, quat_s, kp_s, kd_s, q0, pkp, pkd, pon, form, nojd,
             limit, out, energy):
    """Substeps k0..k1-1 of one control step (the paper profile: no Jdot term), with the goal
    and gain schedules the plan of substep 0 computed; ``energy[0]`` accumulates sum |tau| dt."""
    nv = jac.shape[1]
    for k in range(k0, k1):
        step1(mp, dp)
        jac_site(mp, dp, jac.ctypes.data, jac[3:].ctypes.data, site)
        solve_m(mp, dp, minv_jt.ctypes.data, jac.ctypes.data, 6)
        full_m(mp, dp, mass.ctypes.data)
        mat2quat(quat.ctypes.data, site_xmat[site].ctypes.data)
        lam = np.zeros((6, 6))  # J M^-1 J^T and the twist J qdot, written out
        tw = np.zeros(6)
        for i in range(6):
            for j in range(6):
                acc = 0.0
                for c in range(nv):
                    acc += jac[i, c] * minv_jt[j, c]
                lam[i, j] = acc
            acc = 0.0
            for c in range(nv):
                acc += jac[i, c] * qvel[c]
            tw[i] = acc
        J = np.ascontiguousarray(jac[:, ds:ds + n])
        M = np.ascontiguousarray(mass[ds:ds + n, ds:ds + n])
        compiled.ee_impedance_torque(
            J, lam, M, bias_all[ds:ds + n].copy(), qpos[qs:qs + n].copy(), qvel[ds:ds + n].copy(),
            tw, site_xpos[site].copy(), quat.copy(), pos_s[k], quat_s[k], kp_s[k], kd_s[k], q0,
            pkp, pkd, pon, form, nojd, False, limit, out)
        for i in range(n):
            ctrl[c0 + i] = out[i]
        step2(mp, dp)
        s = 0.0
        for i in range(n):
            s += abs(out[i])
        energy[0] += s * 0.002

def run_python(c, acts):
    for a in acts:
        c.step(a)


def run_fused(c, acts):
    m, d = c._model, c._data
    r, sp = c.reader, c.space
    ds, n = r._dofs.start, r._dofs.stop - r._dofs.start
    out, energy, quat = np.empty(n), np.zeros(1), np.empty(4)
    for a in acts:
        a = sp.validate(a)
        c.substep(0, lambda st: sp.plan(a, st))  # k = 0 in Python: the plan needs a state
        substeps(m._address, d._address, 1, c.n_substeps, d.qpos, d.qvel, d.qfrc_bias, d.site_xpos,
                 d.site_xmat, d.ctrl, c._ctrl.start, r._site, r._qpos.start, ds, n, r._jac,
                 r._minv_jt, r._mass, quat, sp._pos, sp._quat, sp._kp, sp._kd, sp._posture_q0,
                 sp._posture_kp, sp._posture_kd, sp.posture is not None, sp._form_code,
                 sp._no_jdot, r._torque_limit, out, energy)


def run_raw(c, acts):
    m, d = c._model, c._data
    for _ in range(len(acts) * c.n_substeps):
        mujoco.mj_step(m, d)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(ROOT / "data/benchmarks/fused_substeps.csv"))
    args = parser.parse_args()
    make = lambda: free_space_controller(args.robot, "vices", backend="compiled")  # noqa: E731
    actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, make().space.dim))
    run_fused(make(), actions[:2])  # compile
    rows = []
    for r in range(args.repeats):
        ctrls = {}
        for name, fn in (("python", run_python), ("fused", run_fused), ("raw", run_raw)):
            c = make()
            t = time.perf_counter()
            fn(c, actions)
            rows.append({"loop": name, "repeat": r,
                         "control_steps_per_s": args.steps / (time.perf_counter() - t)})
            ctrls[name] = c
        diff = float(np.abs(ctrls["python"]._data.qpos - ctrls["fused"]._data.qpos).max())
        rows[-2]["max_qpos_diff_vs_python"] = diff
    table = pd.DataFrame(rows)
    print(table.to_string(index=False))
    med = table.groupby("loop").median(numeric_only=True)["control_steps_per_s"]
    print(f"\nmedians: python {med['python']:.0f}, fused {med['fused']:.0f} "
          f"({med['fused'] / med['python']:.2f}x), raw {med['raw']:.0f} control steps/s; python "
          f"costs {med['raw'] / med['python']:.1f}x raw, fused "
          f"{med['raw'] / med['fused']:.1f}x raw; "
          f"max qpos difference {table['max_qpos_diff_vs_python'].max():.1e}")
    write_stamped_csv(table, args.out, robot=args.robot, action_space="vices",
                      steps=args.steps)


if __name__ == "__main__":
    main()
