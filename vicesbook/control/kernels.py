"""The end-effector impedance law compiled with numba: the same arithmetic as
:mod:`vicesbook.control.operational`, in one call instead of ~25 small numpy and MuJoCo calls.

The numpy functions in :mod:`vicesbook.control.operational` stay the readable reference (the
notebooks show them). This module re-implements exactly the same law for the 500 Hz loop:

* the orientation error as MuJoCo's ``mju_subQuat`` followed by ``mju_rotVecQuat``;
* the Cholesky factorisation with MuJoCo's ``mju_cholFactor`` pivot floor;
* the three Lambda forms, the null-space posture term (always projected with the full Lambda),
  the ``-Jdot qdot`` term, the bias torques and the saturation.

Tests compare it with the reference on random states of both robots, every form and profile, to
1e-9 N m. Select the path with ``backend="numpy" | "compiled"`` (see
:class:`~vicesbook.control.loop.ArmController`); without numba installed only ``numpy`` exists.
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is pinned in environment.txt
    numba = None

from vicesbook.control.operational import CHOLESKY_MINDIAG

BACKENDS = ("compiled", "numpy")
FORM_CODES = {"full": 0, "decoupled": 1, "blocks": 2}
MJ_PI = math.pi
MJ_MINVAL = 1e-15  # MuJoCo's mjMINVAL (mju_normalize3's threshold)

AVAILABLE = numba is not None


def default_backend() -> str:
    return "compiled" if AVAILABLE else "numpy"


def check_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if backend == "compiled" and not AVAILABLE:
        raise ValueError("backend 'compiled' needs numba (pip install numba); use backend='numpy'")
    return backend


def cached_njit(fn):
    """``numba.njit`` with the on-disk cache (``__pycache__`` beside the source), no fastmath
    (the kernels must equal the numpy reference) and the GIL released; the identity without
    numba."""
    if numba is None:  # pragma: no cover
        return fn
    return numba.njit(cache=True, fastmath=False, nogil=True)(fn)


@cached_njit
def _chol_factor(a, n, out):
    """MuJoCo's mju_cholFactor: lower factor L (row-major, in ``out``) with pivots floored."""
    for i in range(n):
        for j in range(n):
            out[i, j] = a[i, j]
    for j in range(n):
        tmp = out[j, j]
        for k in range(j):
            tmp -= out[j, k] * out[j, k]
        if tmp < CHOLESKY_MINDIAG:
            tmp = CHOLESKY_MINDIAG
        out[j, j] = math.sqrt(tmp)
        inv = 1.0 / out[j, j]
        for i in range(j + 1, n):
            s = out[i, j]
            for k in range(j):
                s -= out[i, k] * out[j, k]
            out[i, j] = s * inv


@cached_njit
def _chol_solve(chol, n, b, x):
    """Solve L L^T x = b (MuJoCo's mju_cholSolve)."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= chol[i, k] * x[k]
        x[i] = s / chol[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= chol[k, i] * x[k]
        x[i] = s / chol[i, i]


@cached_njit
def _quat_mul(a, b, out):
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]


@cached_njit
def orientation_error(quat_goal, quat, out):
    """World-frame rotation vector of ``R_goal R^T``: mju_subQuat then mju_rotVecQuat."""
    neg = np.empty(4)
    neg[0], neg[1], neg[2], neg[3] = quat[0], -quat[1], -quat[2], -quat[3]
    dif = np.empty(4)
    _quat_mul(neg, quat_goal, dif)
    # mju_quat2Vel(res, dif, 1)
    ax, ay, az = dif[1], dif[2], dif[3]
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    if norm < MJ_MINVAL:
        ax, ay, az = 1.0, 0.0, 0.0
    else:
        ax, ay, az = ax / norm, ay / norm, az / norm
    speed = 2.0 * math.atan2(norm, dif[0])
    if speed > MJ_PI:
        speed -= 2.0 * MJ_PI
    lx, ly, lz = ax * speed, ay * speed, az * speed
    # mju_rotVecQuat(res, local, quat)
    if lx == 0.0 and ly == 0.0 and lz == 0.0:
        out[0] = out[1] = out[2] = 0.0
        return
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    # MuJoCo: tmp = w*vec + cross(q_vec, vec); res = vec + 2*cross(q_vec, tmp)
    tx = w * lx + (y * lz - z * ly)
    ty = w * ly + (z * lx - x * lz)
    tz = w * lz + (x * ly - y * lx)
    out[0] = lx + 2.0 * (y * tz - z * ty)
    out[1] = ly + 2.0 * (z * tx - x * tz)
    out[2] = lz + 2.0 * (x * ty - y * tx)


@cached_njit
def ee_impedance_torque(jac, lambda_inv, mass, bias, q, qdot, twist, ee_pos, ee_quat, pos_goal,
                        quat_goal, kp, kd, q0, posture_kp, posture_kd, posture_on, form,
                        jdot_qdot, jdot_on, limit, out):
    """The saturated end-effector impedance torque into ``out`` (n,): see the module docstring.

    ``form``: 0 full, 1 decoupled, 2 blocks. ``posture_on`` / ``jdot_on``: booleans.
    """
    n = q.shape[0]
    a = np.empty(6)
    err = np.empty(3)
    orientation_error(quat_goal, ee_quat, err)
    for i in range(3):
        a[i] = kp[i] * (pos_goal[i] - ee_pos[i]) - kd[i] * twist[i]
        a[3 + i] = kp[3 + i] * err[i] - kd[3 + i] * twist[3 + i]
    if jdot_on:
        for i in range(6):
            a[i] -= jdot_qdot[i]
    force = np.empty(6)
    chol = np.empty((6, 6))
    if form == 0 or form == 2 or posture_on:
        _chol_factor(lambda_inv, 6, chol)
    if form == 0:
        rhs = np.empty(6)
        a0 = np.zeros(n)
        if posture_on:
            for j in range(n):
                a0[j] = posture_kp * (q0[j] - q[j]) - posture_kd * qdot[j]
        for i in range(6):
            s = a[i]
            for j in range(n):
                s -= jac[i, j] * a0[j]
            rhs[i] = s
        _chol_solve(chol, 6, rhs, force)
    elif form == 1:
        sub = np.empty((3, 3))
        sub_chol = np.empty((3, 3))
        part = np.empty(3)
        res = np.empty(3)
        for block in range(2):
            o = 3 * block
            for i in range(3):
                part[i] = a[o + i]
                for j in range(3):
                    sub[i, j] = lambda_inv[o + i, o + j]
            _chol_factor(sub, 3, sub_chol)
            _chol_solve(sub_chol, 3, part, res)
            for i in range(3):
                force[o + i] = res[i]
    else:
        lam = np.empty((6, 6))
        e = np.zeros(6)
        col = np.empty(6)
        for i in range(6):
            e[:] = 0.0
            e[i] = 1.0
            _chol_solve(chol, 6, e, col)
            for r in range(6):
                lam[r, i] = col[r]
        for i in range(3):
            sp = 0.0
            so = 0.0
            for j in range(3):
                sp += lam[i, j] * a[j]
                so += lam[3 + i, 3 + j] * a[3 + j]
            force[i] = sp
            force[3 + i] = so
    for j in range(n):
        s = 0.0
        for i in range(6):
            s += jac[i, j] * force[i]
        out[j] = s
    if posture_on:
        a0 = np.empty(n)
        for j in range(n):
            a0[j] = posture_kp * (q0[j] - q[j]) - posture_kd * qdot[j]
        if form == 0:  # already inside force: tau = J^T Lambda (a - J a0) + M a0
            for r in range(n):
                s = 0.0
                for c in range(n):
                    s += mass[r, c] * a0[c]
                out[r] += s
        else:  # + M a0 - J^T Lambda_full J a0
            ja0 = np.empty(6)
            for i in range(6):
                s = 0.0
                for j in range(n):
                    s += jac[i, j] * a0[j]
                ja0[i] = s
            lam_ja0 = np.empty(6)
            _chol_solve(chol, 6, ja0, lam_ja0)
            for r in range(n):
                s = 0.0
                for c in range(n):
                    s += mass[r, c] * a0[c]
                for i in range(6):
                    s -= jac[i, r] * lam_ja0[i]
                out[r] += s
    for j in range(n):
        v = out[j] + bias[j]
        if v > limit[j]:
            v = limit[j]
        elif v < -limit[j]:
            v = -limit[j]
        out[j] = v


# --- checks on the step's path ------------------------------------------------------------------
@cached_njit
def clip_unit(a, out):
    """``out = min(max(a, -1), 1)`` elementwise (``np.clip(a, -1, 1)`` for finite ``a``);
    returns whether every entry of ``a`` is finite (``out`` is then meaningless)."""
    finite = True
    for i in range(a.shape[0]):
        v = a[i]
        if not math.isfinite(v):
            finite = False
        out[i] = -1.0 if v < -1.0 else (1.0 if v > 1.0 else v)
    return finite


@cached_njit
def all_finite(a, b):
    """Whether every entry of the 1-d arrays ``a`` and ``b`` is finite."""
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    for i in range(b.shape[0]):
        if not math.isfinite(b[i]):
            return False
    return True


# --- the meters ---------------------------------------------------------------------------------
@cached_njit
def add_in_order(total0, total1, values):
    """``(total0 + values[0, 0] + values[1, 0] + ..., total1 + values[0, 1] + ...)``, added one
    by one in row order, as a Python loop would (the reference loop adds each substep's energy
    as it comes; no pairwise summation)."""
    for k in range(values.shape[0]):
        total0 += values[k, 0]
        total1 += values[k, 1]
    return total0, total1


# --- the plan's schedules (vicesbook.control.interpolation, compiled) --------------------------
@cached_njit
def quat_from_rotvec(rotvec, out):
    """Unit quaternion (w x y z) of a rotation vector (``interpolation.quat_from_rotvec``)."""
    angle = math.sqrt(rotvec[0] * rotvec[0] + rotvec[1] * rotvec[1] + rotvec[2] * rotvec[2])
    half = 0.5 * angle
    scale = math.sin(half) / angle if angle > 1e-12 else 0.5
    out[0] = math.cos(half)
    out[1], out[2], out[3] = scale * rotvec[0], scale * rotvec[1], scale * rotvec[2]


@cached_njit
def rotate_quat(rotvec_world, quat, out):
    """``exp([rotvec]x) R`` into ``out`` (``interpolation.rotate_quat``)."""
    rot = np.empty(4)
    quat_from_rotvec(rotvec_world, rot)
    _quat_mul(rot, quat, out)


@cached_njit
def linear_rows(start, end, interpolate, out):
    """Rows ``start + (k / n) (end - start)``, k = 1..n (or ``end`` held: ``interpolate`` off)."""
    n = out.shape[0]
    for k in range(n):
        alpha = (k + 1) / n
        for i in range(start.shape[0]):
            out[k, i] = start[i] + alpha * (end[i] - start[i]) if interpolate else end[i]


@cached_njit
def gain_rows(kp0, kp, zeta0, zeta, interpolate, out_kp, out_kd):
    """Stiffness rows and ``kd = 2 zeta sqrt(kp)`` rows from interpolated kp and zeta."""
    linear_rows(kp0, kp, interpolate, out_kp)
    n = out_kp.shape[0]
    for k in range(n):
        alpha = (k + 1) / n
        for i in range(kp.shape[0]):
            z = zeta0[i] + alpha * (zeta[i] - zeta0[i]) if interpolate else zeta[i]
            out_kd[k, i] = 2.0 * z * math.sqrt(out_kp[k, i])


@cached_njit
def slerp_rows(quat_start, quat_end, interpolate, out):
    """Rows ``exp((k / n) e) R_start`` with ``e = R_end (-) R_start`` (``slerp_schedule``), or
    ``quat_end`` held (``interpolate`` off)."""
    n = out.shape[0]
    if not interpolate:
        for k in range(n):
            out[k, :] = quat_end
        return
    e = np.empty(3)
    orientation_error(quat_end, quat_start, e)
    step = np.empty(3)
    for k in range(n):
        alpha = (k + 1) / n
        step[0], step[1], step[2] = alpha * e[0], alpha * e[1], alpha * e[2]
        rotate_quat(step, quat_start, out[k])


# --- the control period: libmujoco called by symbol name from nopython code ------------------
# The kernel calls libmujoco's C functions as external symbols (numba's ExternalFunction), which
# LLVM resolves when the code is loaded, after ``load_library_permanently`` has made libmujoco's
# symbols visible. No address is baked into the machine code, so numba's on-disk cache holds
# (a ctypes function pointer would be a compile-time constant, and numba refuses to cache it):
# a fresh process loads the period in well under a second instead of compiling it for seconds.
# Pointers travel as integers (``uintp``); ``int`` arguments as ``intc``. The period lives in this
# file, beside the law it inlines, because numba's cache checks only the defining file's stamp:
# an edit to any function the kernel calls must invalidate the kernel's cache too.


def mujoco_library() -> str:
    """The path of the libmujoco shared library that the ``mujoco`` bindings load."""
    import glob
    import os
    import mujoco
    here = os.path.dirname(mujoco.__file__)
    found = sorted(glob.glob(os.path.join(here, "libmujoco.so*")) +
                   glob.glob(os.path.join(here, "libmujoco*.dylib")))
    if not found:
        raise RuntimeError(f"libmujoco not found next to the mujoco bindings in {here}")
    return found[0]


if numba is not None:
    import llvmlite.binding
    from numba import types as _t

    llvmlite.binding.load_library_permanently(mujoco_library())
    _P, _I = _t.uintp, _t.intc

    def _extern(name: str, *args):
        return _t.ExternalFunction(name, _t.void(*args))

    _step1 = _extern("mj_step1", _P, _P)
    _step2 = _extern("mj_step2", _P, _P)
    _jac_site = _extern("mj_jacSite", _P, _P, _P, _P, _I)
    _jac_dot = _extern("mj_jacDot", _P, _P, _P, _P, _P, _I)
    _solve_m = _extern("mj_solveM", _P, _P, _P, _P, _I)
    _full_m = _extern("mj_fullM", _P, _P, _P)
    _mat2quat = _extern("mju_mat2Quat", _P, _P)
    _contact_force = _extern("mj_contactForce", _P, _P, _I, _P)


@cached_njit
def control_period(mj, arrays, arm, law_args, contacts, scratch, out, state):
    """Substeps 0..n_sub-1 of one control period (``mj_step1`` of substep 0 already done
    by the caller), as :class:`vicesbook.control.period.CompiledPeriod` describes.

    The arguments come packed as tuples (:meth:`CompiledPeriod.run` builds them):

    * ``mj = (model address, data address, n_sub, dt)``;
    * ``arrays``: the MjData arrays ``(qpos, qvel, qfrc_bias, site_xpos, site_xmat, geom_xpos,
      geom_xmat, ctrl)``;
    * ``arm = (first ctrl index, site id, site body, first qpos, first dof, jdot on, torque
      limits)``;
    * ``law_args``: :class:`vicesbook.control.action_spaces.KernelArguments` as a plain tuple
      (``law`` 0 joint torque, 1 joint velocity, 2 joint impedance, 3 end-effector impedance);
    * ``contacts = (ncon view, contact-pointer view, arena address, arena as int32, mjContact
      stride, geom1 offset, geom2 offset (all in int32 units), meter masks, torque lever,
      recorded geoms)``;
    * ``scratch = (jac, minv_jt, mass, jdot)``, work arrays of the model's size;
    * ``out``: the :class:`~vicesbook.control.period.PeriodRecord` arrays ``(torque, energy,
      ee_pos, force, normal, geom_pos, geom_mat, ncon)``;
    * ``state``: the last substep's state, written for ``last_state`` ``(J, M, Lambda^-1,
      twist, q, qdot, bias, quat, Jdot qdot)``.
    """
    mp, dp, n_sub, dt = mj
    qpos, qvel, qfrc_bias, site_xpos, site_xmat, geom_xpos, geom_xmat, ctrl = arrays
    c0, site, site_body, qs, ds, jdot_on, limit = arm
    law, target, kp, kd, kv, pos_s, quat_s, q0, pkp, pkd, pon, form = law_args
    (ncon_view, contact_view, arena_addr, arena_i4, stride_i4, geom1_i4, geom2_i4, masks, lever,
     record_geoms) = contacts
    jac, minv_jt, mass, jdot = scratch
    out_tau, out_energy, out_ee, out_force, out_normal, out_gpos, out_gmat, out_ncon = out
    st_j, st_m, st_lam, st_tw, st_q, st_qd, st_b, st_quat, st_jdq = state
    nv = jac.shape[1]
    n = out_tau.shape[1]
    n_meters = masks.shape[0]
    f6 = np.zeros(6)
    tau = np.empty(n)
    acc = np.empty(n)
    for k in range(n_sub):
        if k > 0:
            _step1(mp, dp)
        # --- the state (vicesbook.control.state.StateReader.read) ---
        for i in range(n):
            st_q[i] = qpos[qs + i]
            st_qd[i] = qvel[ds + i]
            st_b[i] = qfrc_bias[ds + i]
        full = law == 3 or k == n_sub - 1  # the joint laws need M at most; the last
        if law >= 2 or full:               # substep reads all of it (for last_state)
            _full_m(mp, dp, mass.ctypes.data)
            for r in range(n):
                for c in range(n):
                    st_m[r, c] = mass[ds + r, ds + c]
        if full:
            _jac_site(mp, dp, jac.ctypes.data, jac[3:].ctypes.data, site)
            _solve_m(mp, dp, minv_jt.ctypes.data, jac.ctypes.data, 6)
            _mat2quat(st_quat.ctypes.data, site_xmat[site].ctypes.data)
            for i in range(6):
                for j in range(6):
                    s = 0.0
                    for c in range(nv):
                        s += jac[i, c] * minv_jt[j, c]
                    st_lam[i, j] = s
                s = 0.0
                for c in range(nv):
                    s += jac[i, c] * qvel[c]
                st_tw[i] = s
                for j in range(n):
                    st_j[i, j] = jac[i, ds + j]
            if jdot_on:
                _jac_dot(mp, dp, jdot.ctypes.data, jdot[3:].ctypes.data,
                         site_xpos[site].ctypes.data, site_body)
                for i in range(6):
                    s = 0.0
                    for c in range(nv):
                        s += jdot[i, c] * qvel[c]
                    st_jdq[i] = s
        # --- the law (vicesbook.control.joint / ee_impedance_torque) ---
        if law == 3:
            ee_impedance_torque(
                st_j, st_lam, st_m, st_b, st_q, st_qd, st_tw, site_xpos[site], st_quat,
                pos_s[k], quat_s[k], kp[k], kd[k], q0, pkp, pkd, pon, form, st_jdq, jdot_on,
                limit, tau)
        else:
            if law == 0:
                for i in range(n):
                    tau[i] = target[k, i] + st_b[i]
            elif law == 1:
                for i in range(n):
                    tau[i] = kv[i] * (target[k, i] - st_qd[i]) + st_b[i]
            else:
                for i in range(n):
                    acc[i] = kp[k, i] * (target[k, i] - st_q[i]) - kd[k, i] * st_qd[i]
                for r in range(n):
                    s = 0.0
                    for c in range(n):
                        s += st_m[r, c] * acc[c]
                    tau[r] = s + st_b[r]
            for i in range(n):  # saturate: minimum(maximum(tau, -limit), limit)
                v = tau[i]
                if v < -limit[i]:
                    v = -limit[i]
                if v > limit[i]:
                    v = limit[i]
                tau[i] = v
        for i in range(n):
            ctrl[c0 + i] = tau[i]
            out_tau[k, i] = tau[i]
        for i in range(3):
            out_ee[k, i] = site_xpos[site, i]
        _step2(mp, dp)
        # --- meters: energy (sum |tau| dt, sum |tau - h| dt), contact forces, geom poses ---
        s = 0.0
        s2 = 0.0
        for i in range(n):
            s += abs(tau[i])
            s2 += abs(tau[i] - st_b[i])
        out_energy[k, 0] = s * dt
        out_energy[k, 1] = s2 * dt
        for mi in range(n_meters):
            out_force[mi, k] = 0.0
            out_normal[mi, k] = 0.0
        ncon = ncon_view[0]
        out_ncon[0] = ncon
        if ncon > 0 and n_meters > 0:
            base = (np.int64(contact_view[0]) - arena_addr) // 4
            if base < 0 or base + ncon * stride_i4 > arena_i4.shape[0]:
                out_ncon[0] = -1  # the contact array is not where the layout says: stop
                return
            for c in range(ncon):
                g1 = arena_i4[base + c * stride_i4 + geom1_i4]
                g2 = arena_i4[base + c * stride_i4 + geom2_i4]
                measured = False
                for mi in range(n_meters):
                    if g1 < 0 or g2 < 0:
                        continue
                    if not ((masks[mi, 0, g1] and masks[mi, 1, g2]) or
                            (masks[mi, 1, g1] and masks[mi, 0, g2])):
                        continue
                    if not measured:
                        _contact_force(mp, dp, c, f6.ctypes.data)
                        measured = True
                    total = math.sqrt(f6[0] * f6[0] + f6[1] * f6[1] + f6[2] * f6[2])
                    if f6[3] != 0.0 or f6[4] != 0.0 or f6[5] != 0.0:
                        total += math.sqrt(f6[3] * f6[3] + f6[4] * f6[4] +
                                           f6[5] * f6[5]) / lever
                    out_force[mi, k] += total
                    out_normal[mi, k] += f6[0]
        for g in range(record_geoms.shape[0]):
            gid = record_geoms[g]
            for i in range(3):
                out_gpos[k, g, i] = geom_xpos[gid, i]
            for i in range(9):
                out_gmat[k, g, i] = geom_xmat[gid, i]
