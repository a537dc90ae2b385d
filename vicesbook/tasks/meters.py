"""What every task measures: episode meters, the current control step's meters, contact forces.

Meters every task reports (``task.meters``, reset each episode):

* ``energy``: time integral of sum_i |tau_i| over the episode, N m s; the paper's proxy for
  electric energy (motor current, hence power, proportional to torque), gravity compensation
  included (a Panda holding still at home costs sum_i |g_i(q_home)| x 50 ms = 1.75 N m s per
  control step without a tool, 2.04 with the door's gripper).
* ``energy_above_gravity``: time integral of sum_i |tau_i - h_i(q, qdot)|, N m s, with h MuJoCo's
  bias torques (``qfrc_bias``: gravity + Coriolis/centrifugal) at the state the torque was
  computed from. At rest h is exactly the gravity torque, so holding still costs 0: what is left
  is the torque spent on accelerating the arm and on pushing the environment.
* Contact force F, sampled at every physics step: the **sum of the magnitudes** of the contact
  forces between the robot (arm and tool) and the environment, N (opposing contacts add up, they
  do not cancel as in the net vector); contact torques (MuJoCo condim 4/6: torsional and rolling
  friction) add ``|tau| / CONTACT_TORQUE_LEVER``. A substep is *in contact* when F > 0.
  ``force_mean_contact`` is the mean of F over the substeps in contact (the paper's "mean force
  applied"), ``force_p95`` its 95th percentile over the same substeps, ``force_max`` the peak,
  ``contact_fraction`` the fraction of substeps in contact, ``force_mean_all`` the mean over every
  substep, free motion included.
* ``joint_limit_hits``: control steps with a joint within ``JOINT_LIMIT_MARGIN`` of its range.
* ``collisions``: control steps with a contact between an arm link (not the tool) and the world.
* ``diverged``: the physics became invalid (MuJoCo flagged bad qpos/qvel/qacc). The episode then
  ends (discount 0) with reward ``-task.divergence_penalty()``, at least the task's harshest
  termination penalty, so that diverging is never a cheaper way out; ``success`` is then 0.
* ``success``: the paper's per-task definition, updated every step.

The current control step (:class:`StepMeters`, ``task.step_meters``): its energy, its peak
contact force, the force over the payload (both as the tasks' force penalties read it) and the
tool position at each substep; the tasks' rewards read it, and ``task.step_record()`` gives a
snapshot of it with the step's reward terms and success (:class:`StepRecord`) to code outside the
task (the Gymnasium wrapper, evaluations, the sim-to-real trials, traces).

Two loops feed the same meters: the reference loop one substep at a time
(:meth:`Meters.add_substep`, :meth:`StepMeters.add_substep`) and the compiled period once per
control step from its record (:meth:`Meters.add_period`, :meth:`StepMeters.set_period`). The two
entry points sit side by side so that they stay the same computation; they agree to 1e-9 (tests:
``tests/test_period.py``), not bit for bit (numpy sums a period's forces pairwise).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import mujoco
import numpy as np

from vicesbook.constants import CONTACT_TORQUE_LEVER, PAYLOAD
from vicesbook.control import kernels
from vicesbook.robots.arm import PHYSICS_TIMESTEP

FORCE_LOG_CAPACITY = 8192  # substeps of contact force preallocated per episode (grows if needed)


@dataclass
class Meters:
    """Episode meters (see the module docstring for definitions and units).

    ``record_force(F)`` logs one substep's contact force into a preallocated buffer (grown by
    doubling), so that the 95th percentile costs nothing until ``summary()``.
    """

    energy: float = 0.0
    energy_above_gravity: float = 0.0
    force_sum: float = 0.0
    force_max: float = 0.0
    force_samples: int = 0
    contact_samples: int = 0
    joint_limit_hits: int = 0
    collisions: int = 0
    diverged: bool = False
    success: float = 0.0
    steps: int = 0
    _forces: np.ndarray = field(default_factory=lambda: np.empty(FORCE_LOG_CAPACITY), repr=False)

    def add_substep(self, tau: np.ndarray, bias: np.ndarray, force: float) -> None:
        """One physics substep of the reference loop: its torque ``tau`` (N m), the bias torque
        ``bias`` of the state it was computed from, and its contact force F (N)."""
        self.energy += float(np.abs(tau).sum()) * PHYSICS_TIMESTEP
        self.energy_above_gravity += float(np.abs(tau - bias).sum()) * PHYSICS_TIMESTEP
        self.record_force(force)

    def add_period(self, energy: np.ndarray, forces: np.ndarray) -> None:
        """The substeps of a compiled period: ``energy`` (k, 2) the kernel's ``sum |tau| dt`` and
        ``sum |tau - h| dt`` per substep (added in order, as the reference adds them), and
        ``forces`` (k,) their contact forces, N."""
        e, g = kernels.add_in_order(float(self.energy), float(self.energy_above_gravity), energy)
        # numpy floats, as ``+=`` of the record's entries made them
        self.energy, self.energy_above_gravity = np.float64(e), np.float64(g)
        self.record_forces(forces)

    def record_force(self, force: float) -> None:
        n = self.force_samples
        if n == self._forces.size:
            self._forces = np.concatenate((self._forces, np.empty(n)))
        self._forces[n] = force
        self.force_samples = n + 1
        self.force_sum += force
        if force > 0.0:
            self.contact_samples += 1
            if force > self.force_max:
                self.force_max = force

    def record_forces(self, forces: np.ndarray) -> None:
        """``record_force`` for several substeps at once (the compiled period's)."""
        n, k = self.force_samples, forces.size
        while n + k > self._forces.size:
            self._forces = np.concatenate((self._forces, np.empty(self._forces.size)))
        self._forces[n:n + k] = forces
        self.force_samples = n + k
        self.force_sum += float(forces.sum())
        contact = forces[forces > 0.0]
        if contact.size:
            self.contact_samples += contact.size
            self.force_max = max(self.force_max, float(contact.max()))

    @property
    def forces(self) -> np.ndarray:
        """F at every substep of the episode so far, N (a view)."""
        return self._forces[:self.force_samples]

    @property
    def force_mean_all(self) -> float:
        """Mean of F over every substep, free motion included, N."""
        return self.force_sum / max(self.force_samples, 1)

    @property
    def force_mean_contact(self) -> float:
        """Mean of F over the substeps in contact (F > 0), N; 0 without contact."""
        return self.force_sum / self.contact_samples if self.contact_samples else 0.0

    @property
    def force_p95(self) -> float:
        """95th percentile of F over the substeps in contact, N; 0 without contact."""
        if not self.contact_samples:
            return 0.0
        f = self.forces
        return float(np.percentile(f[f > 0.0], 95))

    @property
    def contact_fraction(self) -> float:
        """Fraction of the substeps in contact."""
        return self.contact_samples / max(self.force_samples, 1)

    def summary(self) -> dict:
        out = asdict(self)
        for key in ("force_sum", "force_samples", "contact_samples", "_forces"):
            out.pop(key)
        out.update(force_mean_all=self.force_mean_all, force_mean_contact=self.force_mean_contact, force_p95=self.force_p95,
                   contact_fraction=self.contact_fraction)
        return out


@dataclass
class ProxyMeters(Meters):
    """:class:`Meters` of the sim-to-real proxy ``panda_real``, plus ``safety_stops``: 1 when the
    contact force F exceeded the payload (40 N) and the robot stopped, which ends the episode
    (the paper's real-robot safety mechanism); 0 otherwise."""

    safety_stops: int = 0


class ContactForceMeter:
    """Net contact force between two sets of geoms, world frame, N.

    ``net_force(physics)`` sums, over active contacts with one geom in ``geoms_a`` and the other
    in ``geoms_b``, the contact force that the ``a`` side applies to the ``b`` side (a vector:
    opposing contacts cancel); ``measure()`` sums the contacts' force magnitudes (the meters'
    and penalties' F) and their normal components.
    """

    def __init__(self, physics, geoms_a, geoms_b) -> None:
        n = physics.model.ngeom
        self._in_a, self._in_b = np.zeros(n, bool), np.zeros(n, bool)
        self._in_a[np.asarray(physics.bind(geoms_a).element_id)] = True
        self._in_b[np.asarray(physics.bind(geoms_b).element_id)] = True
        self._m, self._d = physics.model.ptr, physics.data.ptr
        self._f6 = np.zeros(6)

    @property
    def in_a(self) -> np.ndarray:
        """(ngeom,) bool: the geoms of side a."""
        return self._in_a

    @property
    def in_b(self) -> np.ndarray:
        """(ngeom,) bool: the geoms of side b."""
        return self._in_b

    def net_force(self) -> np.ndarray:
        d = self._d
        total = np.zeros(3)
        if d.ncon == 0:
            return total
        contact = d.contact
        g1, g2 = contact.geom1, contact.geom2
        a_on_b = self._in_a[g1] & self._in_b[g2]
        relevant = a_on_b | (self._in_b[g1] & self._in_a[g2])
        if not relevant.any():
            return total
        frames = contact.frame
        for i in np.flatnonzero(relevant):
            mujoco.mj_contactForce(self._m, d, int(i), self._f6)
            # contact frame row 0 is the normal, from geom1 to geom2: frame^T f is the force
            # that geom1 applies to geom2
            f_world = self._f6[:3] @ frames[i].reshape(3, 3)
            total += f_world if a_on_b[i] else -f_world
        return total

    def net_wrench(self, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(force, torque)``: the net contact force that side ``a`` applies to side ``b``
        (N, world frame, as :meth:`net_force`) and its torque about ``point`` (N m, including
        the contacts' own torques where their condim carries them). What a force-torque sensor
        between the two sides reads of the contacts, once."""
        d = self._d
        force, torque = np.zeros(3), np.zeros(3)
        if d.ncon == 0:
            return force, torque
        contact = d.contact
        g1, g2 = contact.geom1, contact.geom2
        a_on_b = self._in_a[g1] & self._in_b[g2]
        relevant = a_on_b | (self._in_b[g1] & self._in_a[g2])
        for i in np.flatnonzero(relevant):
            mujoco.mj_contactForce(self._m, d, int(i), self._f6)
            frame = contact.frame[i].reshape(3, 3)
            sign = 1.0 if a_on_b[i] else -1.0
            f_world = sign * (self._f6[:3] @ frame)
            force += f_world
            torque += np.cross(contact.pos[i] - point, f_world) + sign * (self._f6[3:] @ frame)
        return force, torque

    def measure(self) -> tuple[float, float]:
        """``(F, F_normal)`` over the active contacts between the two sets, N.

        F is the sum of the contact force magnitudes ``|f_c|`` (normal and friction), plus, for
        contacts that carry torques (condim 4 or 6), ``|tau_c| / CONTACT_TORQUE_LEVER``. With the
        default condim-3 point contacts no contact transmits a torque: a torque the robot exerts
        on the environment (e.g. twisting the door handle) is a moment of opposing contact forces,
        which the sum of magnitudes counts (the net vector cancels them). ``F_normal`` is the sum
        of the normal components alone (the pressing force of a pad on a surface).
        """
        d = self._d
        if d.ncon == 0:
            return 0.0, 0.0
        contact = d.contact
        g1, g2 = contact.geom1, contact.geom2
        relevant = (self._in_a[g1] & self._in_b[g2]) | (self._in_b[g1] & self._in_a[g2])
        if not relevant.any():
            return 0.0, 0.0
        f6, m = self._f6, self._m
        total = normal = 0.0
        for i in np.flatnonzero(relevant):
            mujoco.mj_contactForce(m, d, int(i), f6)
            normal += f6[0]
            total += math.sqrt(f6[0] * f6[0] + f6[1] * f6[1] + f6[2] * f6[2])
            if f6[3] or f6[4] or f6[5]:
                total += math.sqrt(f6[3] * f6[3] + f6[4] * f6[4] + f6[5] * f6[5]) / \
                    CONTACT_TORQUE_LEVER
        return total, normal

    def any_contact(self) -> bool:
        d = self._d
        if d.ncon == 0:
            return False
        g1, g2 = d.contact.geom1, d.contact.geom2
        return bool(np.any((self._in_a[g1] & self._in_b[g2]) | (self._in_b[g1] & self._in_a[g2])))


class StepMeters:
    """The current control step's accumulators, which the tasks' rewards read.

    Attributes:
        start_energy: the episode's ``energy`` when this step started, N m s.
        force_max: peak contact force F over the step's substeps, N (0 without contact).
        force_excess: ``sum over substeps of max(F - PAYLOAD, 0) / (PAYLOAD n)``: the step's
            time-averaged force over the payload, in payload units (the paper's penalty).
        force_over: ``sum over substeps with F > PAYLOAD of F / n``, N: the time-averaged force
            of the substeps over the payload, whole (the authors' wiping penalty).
        contact_substeps: substeps with F > 0.
        ee_pos: (n, 3) the tool's world position at each substep's state, m.
    """

    def __init__(self, n_substeps: int) -> None:
        self.n_substeps = int(n_substeps)
        self.ee_pos = np.zeros((self.n_substeps, 3))
        self.begin(0.0)

    def begin(self, energy: float) -> None:
        """Start a control step; ``energy``: the episode's energy so far."""
        self.start_energy = energy
        self.force_max = 0.0
        self.force_excess = 0.0
        self.force_over = 0.0
        self.contact_substeps = 0

    def add_substep(self, k: int, ee_pos: np.ndarray, force: float) -> None:
        """Substep ``k`` of the reference loop: the tool position and the contact force F."""
        self.ee_pos[k] = ee_pos
        if force > 0.0:
            self.contact_substeps += 1
            if force > self.force_max:
                self.force_max = force
            if force > PAYLOAD:  # time-averaged, over the payload: the excess in payload units,
                self.force_excess += (force - PAYLOAD) / (PAYLOAD * self.n_substeps)
                self.force_over += force / self.n_substeps  # and the whole force, in N

    def set_period(self, energy: float, ee_pos: np.ndarray, forces: np.ndarray) -> None:
        """A compiled period's substeps (``forces``: their F, ``ee_pos``: their tool
        positions; fewer than n when the physics diverged at the last one)."""
        n = self.n_substeps
        self.start_energy = energy
        self.ee_pos[:len(ee_pos)] = ee_pos
        contact = forces > 0.0
        if not contact.any():  # no contact in the step: what the lines below give, at once
            self.contact_substeps, self.force_max = 0, 0.0
            self.force_excess = self.force_over = 0.0
            return
        self.contact_substeps = int(contact.sum())
        self.force_max = float(forces[contact].max()) if contact.any() else 0.0
        over = forces[forces > PAYLOAD]
        self.force_excess = float(((over - PAYLOAD) / (PAYLOAD * n)).sum())
        self.force_over = float((over / n).sum())


@dataclass(frozen=True)
class StepRecord:
    """One control step as code outside the task sees it (``task.step_record()``).

    Attributes:
        step: control steps so far in the episode (this one included).
        reward_terms: the step's named reward terms (they sum to its reward).
        success: the episode's success so far (the task's definition).
        energy: N m s spent in this step (``sum |tau| dt`` over its substeps).
        force_max, force_excess, force_over, contact_substeps: as :class:`StepMeters`.
        ee_pos: (n, 3) the tool's world position at each substep's state, m (a copy).
        safety_stop: the sim-to-real proxy's safety stop has fired in this episode.
        diverged: the physics diverged in this episode.
    """

    step: int
    reward_terms: dict
    success: float
    energy: float
    force_max: float
    force_excess: float
    force_over: float
    contact_substeps: int
    ee_pos: np.ndarray
    safety_stop: bool
    diverged: bool
