"""The compiled control period: 25 physics substeps, their control law and their meters in one
numba call.

:meth:`vicesbook.control.loop.ArmController.substep` is the readable reference loop: per 2 ms
substep, ``mj_step1``, a :class:`~vicesbook.control.state.RobotState`, the action space's law,
``mj_step2`` and the task's meters, each a Python call. Its Python work costs about three times
the physics. :class:`CompiledPeriod` runs the same period with one Python call:

1. ``mj_step1`` and the reference state read of substep 0, from Python, so that the action
   space's ``plan`` (numpy: decoding, slerp schedules) sees the same :class:`RobotState`;
2. one numba kernel for substeps 0..n-1
   (:func:`vicesbook.control.kernels.control_period`, cached on disk), which calls
   ``libmujoco`` directly by symbol name (``mj_step1``, ``mj_jacSite``, ``mj_solveM``,
   ``mj_fullM``, ``mju_mat2Quat``, ``mj_jacDot``, ``mj_step2``, ``mj_contactForce``) on the
   model's and data's addresses, computes the law of every action space (the joint laws of
   :mod:`vicesbook.control.joint`, the end-effector law of
   :func:`vicesbook.control.kernels.ee_impedance_torque`) and records, per substep, what
   the task's meters need: the torque, ``sum |tau|`` and ``sum |tau - h|``, the tool position,
   contact forces between geom sets (sum of magnitudes, as
   :meth:`vicesbook.tasks.meters.ContactForceMeter.measure`, and the normal components) and the
   pose of chosen geoms.

The kernel reads the contacts (``mjData.ncon`` and the ``mjData.contact`` array) from raw memory.
Their offsets come from ``mujoco.introspect``, MuJoCo's own description of its structs for the
installed version, laid out with ctypes, and are checked against the bindings (``mjData.energy``
and the ``mjContact`` field views) when a period is built; every period also checks its contact
count against ``MjData.ncon``.

Tests (``tests/test_period.py``) compare this path with the reference loop on every action space,
both profiles and both robots, and the tasks' meters on contact-rich episodes, to 1e-9.
``backend="numpy"`` (an action-space option) keeps the reference loop with the numpy laws.
"""

from __future__ import annotations

import ctypes

import mujoco
import numpy as np

from vicesbook.control import kernels

AVAILABLE = kernels.AVAILABLE


# --- raw memory layout of mjData and mjContact, from MuJoCo's introspection --------------------
def _ctype(decl):
    from mujoco.introspect import ast_nodes
    if isinstance(decl, ast_nodes.PointerType):
        return ctypes.c_void_p
    if isinstance(decl, ast_nodes.ArrayType):
        inner = _ctype(decl.inner_type)
        for extent in reversed(decl.extents):
            inner = inner * int(extent)
        return inner
    scalar = {"int": ctypes.c_int, "mjtNum": ctypes.c_double, "mjtBool": ctypes.c_ubyte,
              "mjtByte": ctypes.c_ubyte, "size_t": ctypes.c_size_t, "uintptr_t": ctypes.c_size_t,
              "mjtSize": ctypes.c_int64, "float": ctypes.c_float,
              "uint64_t": ctypes.c_uint64, "int64_t": ctypes.c_int64}
    if decl.name in scalar:
        return scalar[decl.name]
    raise TypeError(f"no ctypes equivalent for {decl.name!r}")


def _layout(struct: str, first: str | None = None):
    """A ctypes Structure of MuJoCo's ``struct`` from field ``first`` on (all of it if None)."""
    from mujoco.introspect import structs
    fields = structs.STRUCTS[struct].fields
    names = [f.name for f in fields]
    start = 0 if first is None else names.index(first)
    members = [(f.name, _ctype(f.type)) for f in fields[start:]]
    return type(f"_{struct}_from_{first}", (ctypes.Structure,), {"_fields_": members})


class DataLayout:
    """Byte offsets of ``ncon``, ``arena`` and ``contact`` in ``mjData`` and of ``geom1`` /
    ``geom2`` in ``mjContact``, for the installed MuJoCo, checked against the bindings."""

    def __init__(self, data: mujoco.MjData) -> None:
        tail = _layout("mjData", "ncon")  # ncon follows the timer array: 8-byte aligned
        energy = data.energy.ctypes.data - data._address
        base = energy - tail.energy.offset
        self.ncon = base
        self.arena = base + tail.arena.offset
        self.contact = base + tail.contact.offset
        contact = _layout("mjContact")
        self.contact_size = ctypes.sizeof(contact)
        self.geom1 = contact.geom1.offset
        self.geom2 = contact.geom2.offset
        if self.contact_size % 4 or self.geom1 % 4 or self.geom2 % 4 or base % 4:
            raise RuntimeError("unexpected mjData / mjContact alignment")
        self.check(data)

    def read(self, data: mujoco.MjData, offset: int, ctype) -> int:
        return ctype.from_address(data._address + offset).value

    def check(self, data: mujoco.MjData) -> None:
        """Raise if the offsets disagree with what the bindings report for ``data``."""
        ncon = self.read(data, self.ncon, ctypes.c_int)
        if ncon != data.ncon:
            raise RuntimeError(f"mjData layout mismatch: ncon read {ncon}, bindings {data.ncon}")
        if data.ncon:
            contacts = data.contact
            address = self.read(data, self.contact, ctypes.c_void_p)
            if address != contacts.dist.ctypes.data:
                raise RuntimeError("mjData layout mismatch: the contact array's address")
            if (contacts.geom1.strides[0] != self.contact_size or
                    contacts.geom1.ctypes.data - address != self.geom1 or
                    contacts.geom2.ctypes.data - address != self.geom2):
                raise RuntimeError("mjContact layout mismatch")


_LAYOUT_CHECKED = False
_PROBE_XML = """<mujoco><worldbody><geom type="plane" size="1 1 0.1"/>
<body pos="0 0 0.09"><freejoint/><geom type="box" size="0.1 0.1 0.1"/></body>
<body pos="0.5 0 0.09"><freejoint/><geom type="sphere" size="0.1"/></body>
</worldbody></mujoco>"""


def check_layout() -> None:
    """Check :class:`DataLayout` once per process on a scene with contacts (a box and a sphere
    resting on a plane): ncon, the contact array's address and the geom fields' offsets."""
    global _LAYOUT_CHECKED
    if _LAYOUT_CHECKED:
        return
    model = mujoco.MjModel.from_xml_string(_PROBE_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    if data.ncon < 2:
        raise RuntimeError("the layout probe scene has no contacts")
    layout = DataLayout(data)
    address = layout.read(data, layout.contact, ctypes.c_void_p)
    for i in range(data.ncon):
        g = [ctypes.c_int.from_address(address + i * layout.contact_size + off).value
             for off in (layout.geom1, layout.geom2)]
        if g != [int(data.contact.geom1[i]), int(data.contact.geom2[i])]:
            raise RuntimeError("mjContact layout mismatch: geom ids")
    _LAYOUT_CHECKED = True


def _view(address: int, ctype, count: int) -> np.ndarray:
    return np.ctypeslib.as_array((ctype * count).from_address(address))


class PeriodRecord:
    """What one compiled period measured, per substep ``k`` (arrays reused between periods).

    Attributes:
        torque: (n_sub, n) applied torques, N m (after saturation).
        energy: (n_sub, 2) ``sum_i |tau_i| dt`` and ``sum_i |tau_i - h_i| dt``, N m s.
        ee_pos: (n_sub, 3) tool position at the substep's state, world frame, m.
        force, normal: (n_meters, n_sub) per geom-set pair: sum of the contact force magnitudes
            (plus contact torques / lever) and sum of the normal components, N.
        geom_pos, geom_mat: (n_sub, n_geoms, 3 | 9) world pose of the recorded geoms after the
            substep (their kinematics of that substep).
    """

    def __init__(self, n_sub: int, n: int, n_meters: int, n_geoms: int) -> None:
        self.torque = np.zeros((n_sub, n))
        self.energy = np.zeros((n_sub, 2))
        self.ee_pos = np.zeros((n_sub, 3))
        self.force = np.zeros((n_meters, n_sub))
        self.normal = np.zeros((n_meters, n_sub))
        self.geom_pos = np.zeros((n_sub, n_geoms, 3))
        self.geom_mat = np.zeros((n_sub, n_geoms, 9))
        self.ncon = np.zeros(1, np.int32)


class CompiledPeriod:
    """One control period of an :class:`~vicesbook.control.loop.ArmController` as one compiled
    call (see the module docstring).

    Args:
        controller: the arm's controller (its action space must use ``backend="compiled"``).
        meters: pairs of boolean geom masks ``(in_a, in_b)`` (length ``ngeom``), e.g. from
            :class:`~vicesbook.tasks.meters.ContactForceMeter`; the contacts between the two sets
            are measured at every substep.
        record_geoms: geom ids whose pose is recorded at every substep.
        contact_torque_lever: m; a contact torque tau counts as the force tau / lever (see
            :data:`vicesbook.constants.CONTACT_TORQUE_LEVER`).
    """

    def __init__(self, controller, meters=(), record_geoms=(),
                 contact_torque_lever: float = 0.05, dt: float | None = None) -> None:
        self._lever = float(contact_torque_lever)
        self._dt = float(controller.model.opt.timestep if dt is None else dt)
        check_layout()
        if not AVAILABLE:
            raise ValueError("the compiled period needs numba (pip install numba)")
        self.controller = c = controller
        m, d = c.model, c.data
        self.layout = DataLayout(d)
        r = c.reader
        nv, n = m.nv, r.dofs.stop - r.dofs.start
        self._scratch = (np.zeros((6, nv)), np.zeros((6, nv)), np.zeros((nv, nv)),
                         np.zeros((6, nv)))
        self._state = (np.zeros((6, n)), np.zeros((n, n)), np.zeros((6, 6)), np.zeros(6),
                       np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(4), np.zeros(6))
        masks = np.zeros((len(meters), 2, m.ngeom), np.uint8)
        for i, (a, b) in enumerate(meters):
            masks[i, 0], masks[i, 1] = a, b
        self._masks = masks
        self._record_geoms = np.asarray(record_geoms, dtype=np.int64).reshape(-1)
        self.record = PeriodRecord(c.n_substeps, n, len(meters), self._record_geoms.size)
        lay = self.layout
        self._ncon = _view(d._address + lay.ncon, ctypes.c_int32, 1)
        self._contact_ptr = _view(d._address + lay.contact, ctypes.c_uint64, 1)
        arena = lay.read(d, lay.arena, ctypes.c_void_p)
        narena = lay.read(d, 0, ctypes.c_int64)  # mjData's first field
        if hasattr(d, "narena") and int(d.narena) != narena:
            raise RuntimeError("mjData layout mismatch: narena")
        self._arena_addr = int(arena)
        self._arena = _view(arena, ctypes.c_int32, narena // 4)
        self._keep = (d,)  # the views above point into d's memory
        rec = self.record
        # the kernel's arguments but the law's, packed once: MjData's arrays never move, so
        # the views stay valid for the period's life (the law's change at every plan)
        self._args_before_law = (
            (m._address, d._address, c.n_substeps, self._dt),
            (d.qpos, d.qvel, d.qfrc_bias, d.site_xpos, d.site_xmat, d.geom_xpos, d.geom_xmat,
             d.ctrl),
            (c.ctrl_slice.start, r.site_id, r.site_body, r.qpos.start, r.dofs.start,
             bool(c.profile.jdot), r.torque_limit))
        self._args_after_law = (
            (self._ncon, self._contact_ptr, self._arena_addr, self._arena, lay.contact_size // 4,
             lay.geom1 // 4, lay.geom2 // 4, self._masks, self._lever, self._record_geoms),
            self._scratch,
            (rec.torque, rec.energy, rec.ee_pos, rec.force, rec.normal, rec.geom_pos,
             rec.geom_mat, rec.ncon),
            self._state)

    def run(self, plan) -> PeriodRecord:
        """``mj_step1``, ``plan(state)`` on the reference state read, then the n substeps.
        Returns the (reused) record; ``controller.last_torque`` is the last substep's torque."""
        c = self.controller
        m, d = c.model, c.data
        mujoco.mj_step1(m, d)
        plan(c.reader.read(d))
        rec = self.record
        kernels.control_period(*self._args_before_law, tuple(c.space.kernel_arguments()),
                               *self._args_after_law)
        if rec.ncon[0] != d.ncon:
            raise RuntimeError(f"the compiled period read {rec.ncon[0]} contacts (-1: outside the "
                               f"arena), MuJoCo reports {d.ncon}: mjData layout mismatch")
        c.finish_period(self)
        return rec

    def has_headroom(self) -> bool:
        """Whether MuJoCo's arena has stayed under half full so far (``maxuse_arena``). MuJoCo's
        C errors (an arena overflow) cannot be raised through the kernel's direct calls: they end
        the process. Beyond half, control steps use the reference loop, where they raise."""
        d = self.controller.data
        return d.maxuse_arena <= 0.5 * self._arena.size * 4

    def __reduce__(self):
        raise TypeError("a CompiledPeriod points into one MjData's memory and cannot be copied "
                        "or pickled; build the environment again")

    def last_state(self):
        """The :class:`RobotState` of the period's last substep (from the kernel's buffers)."""
        from vicesbook.control.state import RobotState
        j, mass, lam, tw, q, qd, b, quat, jdq = (x.copy() for x in self._state)
        return RobotState(q=q, qdot=qd, mass_matrix=mass, bias=b,
                          ee_pos_world=self.record.ee_pos[-1].copy(), ee_quat_world=quat,
                          jac_world=j, ee_twist_world=tw, lambda_inv=lam,
                          torque_limit=self.controller.reader.torque_limit,
                          jdot_qdot=jdq if self.controller.profile.jdot else None)
