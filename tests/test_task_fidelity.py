"""Task fidelity: the soft pad, wiping needs pressing, forces as the paper means them,
substep-resolved rewards, swept via-point checks, divergence penalties, joint observations."""

import math

import mujoco
import numpy as np
import pytest
from dm_control import mjcf

from vicesbook.robots import PHYSICS_TIMESTEP
from vicesbook.robots import tools
from vicesbook.tasks import make
from vicesbook.tasks import door as door_module
from vicesbook.tasks import path_following, wiping
from vicesbook.constants import PAYLOAD
from vicesbook.tasks.meters import ContactForceMeter, Meters

G = 9.81


# --- the soft pad ---------------------------------------------------------------------------------
def _pad_rig(friction: float, cone: str, solref=None):
    """A pad identical to the wiping tool's on a z-slider above a stiff table (default solref,
    priority 1 like the wiping table), pyramidal or elliptic cones."""
    root = mjcf.RootElement()
    root.option.timestep = PHYSICS_TIMESTEP
    root.option.integrator = "implicitfast"
    root.option.cone = cone
    table = root.worldbody.add("geom", type="box", size=[0.3, 0.3, 0.02], pos=[0, 0, -0.02],
                               priority=1, friction=[0.5, 0.005, 0.0001])
    body = root.worldbody.add("body", pos=[0, 0, tools.PAD_HALF_SIZE[2]])
    body.add("joint", type="slide", axis=[0, 0, 1])
    pad = body.add("geom", type="box", size=list(tools.PAD_HALF_SIZE), mass=0.5,
                   priority=tools.PAD_PRIORITY, solimp=list(tools.PAD_SOLIMP),
                   solref=[0.02, 1.0], friction=[friction, 0.005, 0.0001])
    physics = mjcf.Physics.from_mjcf_model(root)
    invweight = float(physics.model.body_invweight0[physics.bind(body).element_id, 0])
    physics.bind(pad).solref = solref or tools.pad_solref(invweight)
    return physics, body, pad, table, invweight


def _press(physics, body, force: float, seconds: float = 3.0):
    """Press the pad down with ``force`` N; return its squeeze history (m) and normal forces (N)."""
    bid = physics.bind(body).element_id
    f6, squeeze, normal = np.zeros(6), [], []
    for _ in range(int(seconds / PHYSICS_TIMESTEP)):
        physics.data.xfrc_applied[bid] = [0, 0, -force, 0, 0, 0]
        physics.step()
        fn = 0.0
        for i in range(physics.data.ncon):
            mujoco.mj_contactForce(physics.model.ptr, physics.data.ptr, i, f6)
            fn += f6[0]
        normal.append(fn)
        squeeze.append(-physics.data.qpos[0])  # the face starts exactly on the table top
    return np.array(squeeze), np.array(normal)


@pytest.mark.parametrize("force", [10.0, 25.0])
@pytest.mark.parametrize("friction", [0.1, 1.0])
def test_pad_settles_at_the_squeeze_its_stiffness_implies(force, friction):
    physics, body, pad, _, invweight = _pad_rig(friction, "elliptic")
    squeeze, normal = _press(physics, body, force)
    load = force + 0.5 * G
    # MuJoCo's model: n rows, each k d r / R with R = (1 - d) / d * invweight, k from solref
    timeconst, dampratio = physics.bind(pad).solref
    d = tools.PAD_IMPEDANCE
    k = 1.0 / (d * d * timeconst * timeconst * dampratio * dampratio)
    n = physics.data.ncon
    assert n == tools.PAD_FACE_CONTACTS
    expected = load * (1.0 - d) * invweight / (n * k * d * d)
    assert expected == pytest.approx(load / tools.PAD_STIFFNESS, rel=1e-9)
    settled = squeeze[-250:]  # the last 0.5 s
    assert settled.mean() == pytest.approx(expected, rel=0.01)
    assert normal[-250:].mean() == pytest.approx(load, rel=0.005)
    assert normal[-250:].std() < 0.001 * load  # no chatter: a steady press
    assert np.all(normal[-250:] > 0)  # continuous contact


def test_pyramidal_cones_would_make_the_pad_stiffness_depend_on_friction():
    """Why the wiping scene uses elliptic cones: MuJoCo's pyramidal regulariser scales with
    mu^2 (1 + mu^2) / 2, so the same pad squeezes 1/200 as much on a mu = 0.1 table."""
    squeezes = {}
    for mu in (0.1, 1.0):
        physics, body, _, _, _ = _pad_rig(mu, "pyramidal")
        squeezes[mu] = _press(physics, body, 25.0)[0][-250:].mean()
    ratio = squeezes[0.1] / squeezes[1.0]
    assert ratio == pytest.approx(0.1 ** 2 * (1 + 0.1 ** 2) / 2, rel=0.05)


def test_the_pad_governs_the_wiping_contact_with_the_sampled_friction():
    env = make("wiping", "panda", "vices", seed=2, observation="lowdim")
    env.reset()
    task = env.task
    assert env.physics.model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    for _ in range(60):
        env.step(wiping.scripted_policy(env))
        if task.pad_in_contact():
            break
    pad = env.physics.bind(task.arm.tool.mjcf_model.find("geom", "pad"))
    contacts = [c for c in env.physics.data.contact
                if pad.element_id in (c.geom1, c.geom2)]
    assert contacts
    for c in contacts:
        np.testing.assert_allclose(c.solref, pad.solref)
        np.testing.assert_allclose(c.solimp, tools.PAD_SOLIMP)
        assert c.friction[0] == pytest.approx(task.friction)
    assert wiping.FRICTION[0] <= task.friction <= wiping.FRICTION[1]


# --- wiping needs pressing ---------------------------------------------------------------------
def _run(env, policy, **kw):
    ts = env.reset()
    while not ts.last():
        ts = env.step(policy(env, **kw))
    return env.task


def test_a_light_touch_wipes_nothing():
    """ee_low pushes at most kp Lambda delta (~2 N here): in contact most of the episode, below
    the threshold, it wipes nothing; the paper's 'not enough force to wipe'."""
    env = make("wiping", "panda", "ee_low", seed=0, observation="lowdim")
    task = _run(env, wiping.scripted_policy)
    m = task.meters
    assert m.contact_fraction > 0.5
    assert m.force_mean_contact < 0.5 * wiping.WIPE_FORCE_THRESHOLD
    assert task.wiped.sum() == 0 and m.success == 0.0


@pytest.mark.parametrize("robot", ["panda", "sawyer"])
def test_pressing_wipes_with_a_moderate_force(robot):
    env = make("wiping", robot, "vices", seed=0, observation="lowdim")
    task = _run(env, wiping.scripted_policy)
    m = task.meters
    assert m.success == 1.0
    assert wiping.WIPE_FORCE_THRESHOLD < m.force_mean_contact < PAYLOAD


def test_contact_reward_counts_the_substeps_in_contact():
    env = make("wiping", "panda", "vices", seed=0, observation="lowdim")
    task = env.task
    f6 = np.zeros(6)
    counts = []

    def count(physics, random_state):
        pad = physics.model.name2id(task.arm.tool.mjcf_model.find("geom", "pad").full_identifier,
                                    "geom")
        top = physics.bind(task.table.top).element_id
        touching = False
        for i, c in enumerate(physics.data.contact):
            if {c.geom1, c.geom2} == {pad, top}:
                mujoco.mj_contactForce(physics.model.ptr, physics.data.ptr, i, f6)
                touching |= f6[0] > 0
        counts[-1] += touching

    env.add_extra_hook("after_substep", count)
    ts = env.reset()
    partial = 0
    while not ts.last():
        counts.append(0)
        ts = env.step(wiping.scripted_policy(env))
        expected = wiping.CONTACT_REWARD * counts[-1] / 25
        assert task.last_reward_terms["contact"] == pytest.approx(expected)
        partial += 0 < counts[-1] < 25
    assert sum(counts) > 0 and partial > 0  # steps with partial contact do occur


# --- forces and energy --------------------------------------------------------------------------
def test_force_meter_sums_magnitudes_where_the_net_vector_cancels():
    """A frictionless ball of mass m in a ~90-degree V-groove: each wall pushes
    m g / (2 cos theta); the net force is m g, the sum of the magnitudes m g / cos theta
    (~1.41 m g)."""
    root = mjcf.RootElement()
    root.option.timestep = PHYSICS_TIMESTEP
    walls = [root.worldbody.add("geom", type="box", size=[0.2, 0.2, 0.01],
                                pos=[s * 0.1, 0, 0], euler=[0, s * 45, 0], condim=1)
             for s in (-1, 1)]
    body = root.worldbody.add("body", pos=[0, 0, 0.2])
    body.add("joint", type="slide", axis=[0, 0, 1])
    mass = 2.0
    ball = body.add("geom", type="sphere", size=[0.05], mass=mass, condim=1)
    physics = mjcf.Physics.from_mjcf_model(root)
    for _ in range(1500):
        physics.step()
    meter = ContactForceMeter(physics, [ball], walls)
    total, normal = meter.measure()
    assert physics.data.ncon == 2
    # vertical balance: 2 N cos(theta) = m g, theta the walls' normals' angle from vertical
    cos_theta = abs(physics.data.contact[0].frame[2])
    assert cos_theta == pytest.approx(math.cos(math.radians(45)), rel=0.05)
    assert np.linalg.norm(meter.net_force()) == pytest.approx(mass * G, rel=0.01)
    assert total == pytest.approx(mass * G / cos_theta, rel=0.01)
    assert normal == pytest.approx(total, rel=1e-9)  # frictionless: all normal


def test_meters_report_contact_statistics():
    m = Meters()
    for f in [0.0, 0.0, 10.0, 20.0, 30.0, 0.0, 40.0, 0.0]:
        m.record_force(f)
    assert m.contact_fraction == 0.5
    assert m.force_mean_contact == 25.0
    assert m.force_mean_all == 12.5
    assert not hasattr(m, "force_mean")  # the ambiguous alias is gone
    assert m.force_max == 40.0
    assert m.force_p95 == pytest.approx(np.percentile([10, 20, 30, 40], 95))
    out = m.summary()
    assert {"force_mean_all", "force_mean_contact", "force_p95", "contact_fraction",
            "energy_above_gravity"} <= set(out)
    big = Meters()
    for _ in range(20000):  # beyond the preallocated buffer
        big.record_force(1.0)
    assert big.force_samples == 20000 and big.force_p95 == 1.0


def test_energy_above_gravity_is_the_integral_of_torque_minus_bias():
    env = make("door", "panda", "vices", seed=0)
    task = env.task
    logged = []
    dofs = task.controller.reader.dofs
    env.add_extra_hook("after_substep", lambda physics, random_state: logged.append(
        (physics.data.actuator_force.copy(), physics.data.qfrc_bias[dofs].copy())))
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.step(rng.uniform(-1, 1, env.action_spec().shape))
    tau = np.array([t for t, _ in logged])
    bias = np.array([b for _, b in logged])
    expected = np.abs(tau - bias).sum() * PHYSICS_TIMESTEP
    assert task.meters.energy_above_gravity == pytest.approx(expected, rel=1e-9)
    # holding still (zero delta): the torque is the gravity torque, energy above it ~0
    env = make("path_following", "panda", "ee_medium", seed=0)
    env.reset()
    zero = env.task.controller.space.encode(delta_pos=np.zeros(3), delta_ori=np.zeros(3))
    for _ in range(40):
        env.step(zero)
    m = env.task.meters
    assert m.energy_above_gravity < 0.02 * m.energy


def test_door_force_penalty_is_the_time_averaged_excess_over_the_payload():
    env = make("door", "panda", "ee_high", seed=0)
    task = env.task
    ts = env.reset()
    total = 0.0
    while not ts.last():
        ts = env.step(door_module.scripted_policy(env))
        forces = task.meters.forces[-25:]
        expected = -door_module.FORCE_WEIGHT * np.maximum(forces - PAYLOAD, 0).mean() / PAYLOAD
        assert task.last_reward_terms["force"] == pytest.approx(expected, abs=1e-12)
        total += expected
    assert task.meters.force_max > PAYLOAD  # the first-contact spike exceeds the payload...
    assert -0.2 < total < 0  # ...but lasts a few substeps: a small penalty, not a step's worth


@pytest.mark.parametrize("form", wiping.FORCE_PENALTIES)
def test_wiping_force_penalty_follows_its_form(form):
    """lineage (default): 0.001 per N of the whole force in substeps over the payload, averaged
    over the step; excess: 0.05 per payload of excess. ee_high's scripted press crosses 40 N."""
    env = make("wiping", "panda", "ee_high", seed=0, observation="lowdim", force_penalty=form)
    task = env.task
    ts = env.reset()
    penalised = 0
    while not ts.last():
        ts = env.step(wiping.scripted_policy(env))
        f = task.meters.forces[-25:]
        over = f > PAYLOAD
        if form == "lineage":
            expected = -wiping.FORCE_PER_NEWTON * np.where(over, f, 0.0).mean()
            if over.any():  # the whole force counts: more than 0.04 per substep over 40 N
                assert task.last_reward_terms["force"] < -0.001 * PAYLOAD * over.sum() / 25
        else:
            expected = -wiping.FORCE_WEIGHT * np.where(over, f - PAYLOAD, 0.0).mean() / PAYLOAD
        assert task.last_reward_terms["force"] == pytest.approx(expected, abs=1e-12)
        penalised += over.any()
    assert penalised > 10 and task.meters.force_max > PAYLOAD


def test_pressing_harder_costs_force_and_penalty_without_wiping_more():
    """The scripted press on vices, kz 100: 0.5 cm below the surface stays under the 10 N wipe
    threshold (nothing wiped); 2 and 4 cm wipe everything, the deeper press with more force
    and a larger penalty in both forms."""
    from vicesbook.experiments.studies import pressing_study

    t = pressing_study(depths=(0.005, 0.02, 0.04), stiffness_z=(100.0,), seeds=(0,))
    assert t["force_mean_contact"].is_monotonic_increasing
    assert t["force_mean_contact"].iloc[0] < wiping.WIPE_FORCE_THRESHOLD
    assert list(t["wiped"]) == [0.0, 1.0, 1.0] and list(t["wipe_reward"]) == [0.0, 40.0, 40.0]
    for form in ("lineage", "excess"):
        assert t[f"penalty_{form}"].iloc[0] == 0.0
        assert t[f"penalty_{form}"].iloc[2] > t[f"penalty_{form}"].iloc[1] > 0.0
    assert wiping.force_penalties([41.0] * 25) == pytest.approx(
        {"lineage": 0.041, "excess": 0.05 / 40})


def test_wiping_force_penalty_names_its_forms():
    with pytest.raises(ValueError, match="force_penalty 'bogus'.*lineage, excess"):
        make("wiping", "panda", "vices", observation="lowdim", force_penalty="bogus")
    with pytest.raises(ValueError, match="force_weight must be a finite number >= 0"):
        make("wiping", "panda", "vices", observation="lowdim", force_weight=-1.0)


def test_wiping_force_weight_scales_the_penalty():
    terms = []
    for weight in (None, 4 * wiping.FORCE_PER_NEWTON):
        env = make("wiping", "panda", "ee_high", seed=0, observation="lowdim",
                   force_weight=weight)
        env.reset()
        terms.append([])
        for _ in range(40):
            env.step(wiping.scripted_policy(env))
            terms[-1].append(env.task.last_reward_terms["force"])
    base, scaled = np.array(terms[0]), np.array(terms[1])
    assert (base < 0).any()
    np.testing.assert_allclose(scaled, 4 * base, rtol=1e-12, atol=0)


# --- via-points on the swept path ---------------------------------------------------------------
def test_segment_check_sees_a_pass_between_endpoints():
    a, b = np.array([0.0, -0.08, 0.0]), np.array([0.0, 0.08, 0.0])
    center, r = np.array([0.0, 0.0, 0.03]), 0.05
    assert np.linalg.norm(a - center) > r and np.linalg.norm(b - center) > r
    assert path_following.first_segment_within(np.array([a, b]), center, r) == 0
    assert path_following.first_segment_within(np.array([a, b]), center + [0, 0, 0.03], r) is None
    poly = np.array([a, a + [0, 0.01, 0], b])
    assert path_following.first_segment_within(poly, center, r) == 1


def test_segment_check_s_quick_rejection_never_changes_the_answer():
    """first_segment_within's bounding-ball test rejects only where the exact test finds no
    segment: random 26-point paths (one control step's substeps) around via-points placed at,
    inside and just outside the hit radius of the path's closest approach."""
    rng = np.random.default_rng(0)
    r = path_following.HIT_RADIUS
    rejected = 0
    for _ in range(3000):
        path = np.cumsum(rng.normal(0, rng.choice([1e-4, 2e-3, 1e-2]), (26, 3)), axis=0)
        center = path[rng.integers(26)] + rng.normal(0, 1, 3) * rng.choice([0.5, 1.0, 2.0]) * r
        exact = path_following._first_segment_within_exact(path, center, r)
        assert path_following.first_segment_within(path, center, r) == exact
        spread = np.linalg.norm(path - path[-1], axis=1).max()
        rejected += np.linalg.norm(center - path[-1]) > r + spread + 1e-9
    assert rejected > 500  # the quick test is taken, not only the exact one


def test_via_point_passed_within_a_step_is_counted():
    """Endpoints of a step outside the sphere, the swept path through it: the hit counts."""
    def run(via=None, steps=4):
        env = make("path_following", "panda", "ee_high", seed=0)
        env.reset()
        task = env.task
        action = task.controller.space.encode(delta_pos=np.array([0.0, 0.05, 0.0]),
                                              delta_ori=np.zeros(3))
        for i in range(steps):
            start = task._ee(env.physics).copy()
            if via is not None and i == steps - 1:
                task.via_points[0] = via
            env.step(action)
        return task, start, np.vstack((task.step_meters.ee_pos, task._ee(env.physics)))

    _, start, path = run()
    end = path[-1]
    length = np.linalg.norm(end - start)
    assert length > 0.01  # ee_high moves 1.5 cm per step here
    mid = path[len(path) // 2]
    normal = np.cross(end - start, [1.0, 0.0, 0.0])
    normal /= np.linalg.norm(normal)
    r = path_following.HIT_RADIUS
    center = mid + normal * math.sqrt(r * r - (0.4 * length) ** 2)
    assert np.linalg.norm(start - center) > r and np.linalg.norm(end - center) > r
    assert path_following.first_segment_within(path, center, r) is not None
    task, _, path2 = run(via=center)
    np.testing.assert_allclose(path2, path)  # same seed, same actions, same path
    assert task.n_hit == 1
    assert task.last_reward_terms["hit"] == path_following.HIT_BONUS


def test_phase2_divergence_also_charges_the_remaining_energy():
    env = make("path_following", "panda", "vices", seed=0,
               energy_penalty=path_following.PHASE2_ENERGY_PENALTY)
    env.reset()
    for _ in range(10):
        env.step(np.zeros(env.action_spec().shape))
    m = env.task.meters
    per_step = m.energy / m.steps
    env.physics.data.qvel[:] = 1e12
    ts = env.step(np.zeros(env.action_spec().shape))
    expected = path_following.HIT_BONUS + path_following.PHASE2_ENERGY_PENALTY * per_step * 190
    assert ts.last() and ts.reward == pytest.approx(-expected)
    assert m.success == 0.0


# --- observations ---------------------------------------------------------------------------------
@pytest.mark.parametrize("task, options", [("path_following", {}), ("door", {}),
                                           ("wiping", {"observation": "lowdim"})])
def test_joint_observations_are_an_option(task, options):
    env = make(task, "panda", "vices", seed=0, **options)
    assert "joint_pos" not in env.observation_spec()
    env = make(task, "panda", "vices", seed=0, joint_observations=True, **options)
    obs = env.reset().observation
    joints = env.physics.bind(env.task.arm.joints)
    np.testing.assert_allclose(obs["joint_pos"], joints.qpos)
    np.testing.assert_allclose(obs["joint_vel"], joints.qvel)
    assert obs["joint_pos"].shape == (7,)
