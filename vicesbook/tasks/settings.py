"""Task settings: the choices the paper leaves open, as one frozen object per task with named
presets, like :class:`~vicesbook.control.profile.ControllerProfile` for the controller.

Two presets per task:

* ``paper_text`` (the default): the settings this project chose from the paper's text where the
  paper is silent (tranche 1 of the campaign ran them; every earlier run loads as them);
* ``lineage``: the authors' own task code (their 2019 robosuite fork: ``PandaDoor``,
  ``FreeSpaceTrajEnv``, ``WipeForceEnv`` and the dump of their run arguments), value for value
  where our scene allows it. Each field's docstring line below gives its source.

Both presets keep the observation and action interfaces identical, so one policy can be
evaluated under either (``evaluate(..., task_options={"settings": "lineage"})``).

Build: ``make(task, ..., settings="lineage")``, ``settings=DoorSettings(...)``, or a dict of
fields (a run's config stores ``to_dict()``); ``resolve_settings(task, "lineage").replace(
unsafe_success="keep")`` changes one field (named ``custom``); ``{"base": "paper_text", "take":
"lineage", "fields": ["start"]}`` (:func:`mixed_settings`) takes named fields from the other
preset, which is how the campaign's sensitivity runs isolate one field group.

Fields shared by every task:

``unsafe_success``
    ``keep`` (paper_text): an episode that a joint limit or an arm collision ends keeps the
    success it had reached; ``zero`` (lineage): such an episode scores 0, as a divergence
    always does. The authors' code ends the episode there with the collision penalty; their
    success metric (``percent_viapoints_``) is whatever was reached, but the paper says the
    joint-space door policies "are unable to ... open the door without reaching joint limits"
    and counts them as failures. ``zero`` is that reading.
``joint_limit_margin``
    rad from a joint's range end that counts as a limit hit: 0.01 (paper_text); 0.1 (lineage:
    the tolerance of ``_check_q_limits`` in the authors' arm base).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

UNSAFE_SUCCESS = ("keep", "zero")
DOOR_STARTS = ("home", "on_handle")
DOOR_REWARDS = ("paper_text", "lineage")
DOOR_FORCE_PENALTIES = ("excess_mean", "wrist_over_threshold")
ARM_CONTACT = ("penalty", "terminate")
PATH_DENSE = ("inverse", "tanh")
PATH_HIT_CHECKS = ("swept", "step_end")
PATH_AFTER_COMPLETION = ("zero", "last_point")
WIPE_RULES = ("force_window", "proximity")
WIPE_FORCE_PENALTIES = ("task_option", "over_max")
PRESETS_NAMES = ("paper_text", "lineage")

# The authors' PandaDoor start (gripper_on_handle): q7 = 2.28768505 rad of the Panda's 2.8973
# limit, 0.6096 rad from it.
ON_HANDLE_LAST_JOINT = 2.28768505  # rad, the authors' Panda joint 7
PANDA_Q7_LIMIT = 2.8973  # rad


@dataclass(frozen=True)
class _Settings:
    name: str = "custom"
    unsafe_success: str = "keep"
    joint_limit_margin: float = 0.01

    _choices = {"unsafe_success": UNSAFE_SUCCESS}

    def __post_init__(self) -> None:
        for field, choices in self._choices.items():
            value = getattr(self, field)
            if value not in choices:
                raise ValueError(f"{type(self).__name__}: unknown {field} {value!r}; choose one "
                                 f"of {', '.join(choices)}")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("float", "int") and not (isinstance(value, (int, float))
                                                  and value == value and value >= 0):
                raise ValueError(f"{type(self).__name__}: {f.name} must be a number >= 0, got "
                                 f"{value!r}")

    def replace(self, **changes):
        """A copy with some fields changed (named ``custom`` unless ``name`` is given)."""
        values = asdict(self)
        values["name"] = "custom"
        unknown = set(changes) - set(values)
        if unknown:
            raise ValueError(f"unknown {type(self).__name__} field(s) "
                             f"{', '.join(sorted(unknown))}; fields: "
                             f"{', '.join(f.name for f in fields(self))}")
        values.update(changes)
        return type(self)(**values)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class DoorSettings(_Settings):
    """The door's settings (see :mod:`vicesbook.tasks.door` for the terms they select).

    ``start``: ``home`` (paper_text: the arm's nominal home pose, the cage around the handle);
    ``on_handle`` (lineage): the Panda's joint 7 ``on_handle_margin`` = 0.61 rad from its
    limit, as in the authors' ``PandaDoor`` start with ``gripper_on_handle`` (q7 = 2.2877 of
    2.897 rad), the other joints at home. Their full posture grasps their handle with the
    Franka hand; our closed gripper cages a vertical bar from above, so we keep what matters
    for the paper's joint-limit finding: how far the wrist can turn, in the direction that
    turning with the door asks for, before its limit (here the lower one: q7 = -2.2877; see
    :func:`vicesbook.tasks.door.on_handle_qpos`). Joints 1-6 then level the tool, which the
    turn alone tilts 14.6 deg (joint 7's axis is 7.3 deg off the vertical at home), so the
    cage holds the vertical bar without touching it, as at home
    (:func:`vicesbook.tasks.door.level_on_handle_qpos`; fifth registration of ``plan.toml``).
    Turning the tool with the leaf then meets joint 7's limit at ~44 deg of door angle,
    holding its start orientation brings link 7 against the leaf at ~47 deg, and turning it
    by half the door angle opens the door. Other arms (transfer) start at home, as the
    authors' code starts only the Panda on the handle.
    ``reward``: ``paper_text`` (progress, a goal bonus of 1 per step, see the door module) or
    ``lineage`` (the authors' terms: +500 per step within 0.05 rad of their 1.04 rad goal and
    slower than 0.1 rad/s, else 30 (1.04 - |1.04 - theta|) - 10 theta_dot; their handle term,
    +1 with the tool centre within 5 cm of the handle axis in x-y and 2 cm in z, else
    0.5 (1 - tanh(3 d)); an arm contact or a joint limit gives ``arm_contact_penalty``
    *instead of* the step's other terms. The 1.04 rad goal and the handle term, which their
    run arguments switch on, were added at the fourth registration of ``plan.toml``, before
    any lineage door run; success is scored against the paper's 60 deg in both presets).
    ``force_penalty``: ``excess_mean`` (paper_text: the time-averaged excess of the summed
    contact-force magnitudes over the 40 N payload, per payload, x ``force_weight`` 1.0);
    ``wrist_over_threshold`` (lineage: the wrist's net contact force |F| and torque |tau| at
    the end of the control step, as the authors' force-torque sensor read once per policy
    step: ``force_weight`` (0.01, their ``excess_force_penalty_mul``) x |F| if |F| >
    ``force_threshold``, plus 10 x that factor x |tau| if |tau| > a tenth of the threshold, in
    N m). ``force_threshold``: 40 N, the paper's payload. Their training script passes its
    run arguments' ``pressure_threshold_max`` (default 100 N, torque threshold 10 N m) to
    ``PandaDoor``, which sets the threshold from its ``Door_task_config.hjson``; whether the
    argument overrides that file is not in the code we read (``replace(force_threshold=100.0)``
    gives the other reading).
    ``arm_contact``: ``penalty`` (paper_text: -``arm_contact_penalty`` = 1 per step an arm link
    touches the door) or ``terminate`` (lineage: the episode ends, penalty 20, their run
    arguments' ``arm_collision_penalty``; ``PandaDoor`` reads it from its task config, whose
    value is not in the code we read). ``hinge_friction`` (N m) and ``hinge_damping`` (N m s/rad):
    2.5 and 1.0 in both presets (their run arguments have ``change_door_friction`` false, so
    the door's own MJCF values applied, which the code we read does not give).
    ``horizon_steps``: 200 (paper_text: 10 s, :data:`vicesbook.tasks.door.TIME_LIMIT`) / 1024
    (lineage: their run arguments' ``horizon``, which their ``PandaDoor`` takes as its
    ``horizon``, as path following and wiping do; added at the fourth registration of
    ``plan.toml``, before any lineage door run).

    Where the lineage door still differs from the authors' code (read for tranche 2's audit;
    kept, since the preset is registered and its runs were trained with it; each difference is
    one control step or a few newtons): their ``reward`` reads the hinge angle and velocity and
    the handle position that their previous observation stored (robosuite's step computes the
    reward before the new observation), so one control step old, where ours reads the step's
    end; their wrist sensor's raw reading includes the weight of the hand below it (its bias is
    recorded at the first step, never subtracted), where ours is the net contact wrench; and
    their arm-contact test counts a robot link touching anything (their door scene has a
    table), where ours counts the arm's links touching the door, the only thing in our scene
    (door code: ``PandaDoor.reward`` and ``_get_observation``; base env: ``_post_action`` and
    ``_check_arm_contact``, in their 2019 robosuite fork).
    """

    start: str = "home"
    on_handle_margin: float = PANDA_Q7_LIMIT - ON_HANDLE_LAST_JOINT
    reward: str = "paper_text"
    force_penalty: str = "excess_mean"
    force_weight: float = 1.0
    force_threshold: float = 40.0
    arm_contact: str = "penalty"
    arm_contact_penalty: float = 1.0
    hinge_friction: float = 2.5
    hinge_damping: float = 1.0
    horizon_steps: int = 200

    _choices = {"unsafe_success": UNSAFE_SUCCESS, "start": DOOR_STARTS, "reward": DOOR_REWARDS,
                "force_penalty": DOOR_FORCE_PENALTIES, "arm_contact": ARM_CONTACT}


@dataclass(frozen=True)
class PathSettings(_Settings):
    """Path following's settings (see :mod:`vicesbook.tasks.path_following`).

    ``dense``: ``inverse`` (paper_text: ``dense_weight`` 0.1 / (1 + d / 5 cm)) or ``tanh``
    (lineage: ``dense_weight`` 30 (1 - tanh(5 d)), their ``distance_reward_weight``; the step
    of a hit earns the hit bonus instead). ``hit_bonus``: 10 / 100 (their
    ``via_point_reward``). ``completion_bonus_per_step``: 0.5 / 25 (their
    ``end_bonus_multiplier``) x the remaining steps. ``horizon_steps``: 200 (10 s) / 1024 (their
    ``horizon``). ``after_completion``: ``zero`` (paper_text: no dense term once all four are
    passed) or ``last_point`` (lineage: the last via-point stays the target and the dense term
    keeps paying). ``hit_check``: ``swept`` (paper_text: the path swept during the step enters
    the 5 cm sphere) or ``step_end`` (lineage: the distance at the step's end, as their
    ``reward``).
    """

    dense: str = "inverse"
    dense_weight: float = 0.1
    hit_bonus: float = 10.0
    completion_bonus_per_step: float = 0.5
    horizon_steps: int = 200
    after_completion: str = "zero"
    hit_check: str = "swept"

    _choices = {"unsafe_success": UNSAFE_SUCCESS, "dense": PATH_DENSE,
                "after_completion": PATH_AFTER_COMPLETION, "hit_check": PATH_HIT_CHECKS}


@dataclass(frozen=True)
class WipingSettings(_Settings):
    """Surface wiping's settings (see :mod:`vicesbook.tasks.wiping`).

    ``wipe_rule``: ``force_window`` (paper_text: the pad's mean normal force over a 10 ms
    window >= ``wipe_threshold`` = 10 N, the element under the pad's face) or ``proximity``
    (lineage: at the end of a control step, with the pad touching the table, every element
    whose centre lies within 2 cm above the pad's bottom plane and inside its footprint; no
    force threshold, as their ``WipeForceEnv.reward``). ``wipe_reward``: 1 / 20 (their
    ``unit_wiped_reward``) per element. ``completion_bonus``: 10 / 50 (their 50 x
    (``wipe_contact_reward`` + 0.5)). ``contact_reward``: 0.01 x the fraction of substeps in
    contact (paper_text) / 0.001 per step with any pad contact (lineage).
    ``pressing_reward`` (lineage only, 0 in paper_text): ``pressing_reward`` (0.5, their
    ``wipe_contact_reward``) + 0.01 |F| per step while ``touch_threshold`` (lineage 1 N) < |F|
    <= ``pressure_max`` (lineage 100 N, their ``pressure_threshold_max``); |F| is the pad's
    net contact force at the step's end. ``force_penalty``: ``task_option`` (paper_text: the
    task's own ``force_penalty`` / ``force_weight`` options, as tranche 1 ran them) or
    ``over_max`` (lineage: ``force_weight`` 0.01 x |F| per step when |F| > ``pressure_max``,
    their ``excess_force_penalty_mul``). ``unsafe_penalty``: 10 / 20 (their
    ``arm_collision_penalty``), ending the episode in both presets; ``unsafe_replaces``:
    False / True (their penalty replaces the step's other terms).
    Where the lineage values come from: their training script builds ``WipeForceEnv`` with
    ``touch_threshold``, ``pressure_threshold_max``, ``arm_collision_penalty``,
    ``wipe_contact_reward``, ``unit_wiped_reward`` and ``excess_force_penalty_mul`` from its run
    arguments (id 3296930972, ``createEnvironments``), whose defaults (``default.json``, applied
    before any per-task config: id 2752113447, ``load_defaults``) are the dump in id 3407635281:
    1, 100, -20, 0.5, 20, 0.01. ``WipeForceEnv``'s own constructor defaults (5, 30, -50, 0.01),
    which the script always overrides, were this preset's first values, and paid the 0.5
    pressing reward of the run arguments beside them; the fourth registration of ``plan.toml``
    (before any lineage wiping run) made them the run arguments' values throughout. Not
    modelled: their extra 10 x ``wipe_contact_reward`` per step with more than 50 MuJoCo
    contacts (a count of their tool's and sensors' geoms, which ours does not have).
    ``horizon_steps``: 300 (paper_text: 15 s, :data:`vicesbook.tasks.wiping.TIME_LIMIT`) / 1024
    (lineage: their run arguments' ``horizon``, in the dump of a ``WipeForce`` run; added at
    the fourth registration of ``plan.toml``, before any lineage wiping run).
    """

    wipe_rule: str = "force_window"
    wipe_threshold: float = 10.0
    proximity: float = 0.02
    wipe_reward: float = 1.0
    completion_bonus: float = 10.0
    contact_reward: float = 0.01
    pressing_reward: float = 0.0
    touch_threshold: float = 5.0
    pressure_max: float = 30.0
    force_penalty: str = "task_option"
    force_weight: float = 0.01
    unsafe_penalty: float = 10.0
    unsafe_replaces: bool = False
    horizon_steps: int = 300

    _choices = {"unsafe_success": UNSAFE_SUCCESS, "wipe_rule": WIPE_RULES,
                "force_penalty": WIPE_FORCE_PENALTIES}


SETTINGS_CLASSES = {"door": DoorSettings, "path_following": PathSettings,
                    "wiping": WipingSettings}

PRESETS: dict[str, dict[str, _Settings]] = {
    "door": {
        "paper_text": DoorSettings(name="paper_text"),
        "lineage": DoorSettings(name="lineage", unsafe_success="zero", joint_limit_margin=0.1,
                                start="on_handle", reward="lineage",
                                force_penalty="wrist_over_threshold", force_weight=0.01,
                                arm_contact="terminate", arm_contact_penalty=20.0,
                                horizon_steps=1024),
    },
    "path_following": {
        "paper_text": PathSettings(name="paper_text"),
        "lineage": PathSettings(name="lineage", unsafe_success="zero", joint_limit_margin=0.1,
                                dense="tanh", dense_weight=30.0, hit_bonus=100.0,
                                completion_bonus_per_step=25.0, horizon_steps=1024,
                                after_completion="last_point", hit_check="step_end"),
    },
    "wiping": {
        "paper_text": WipingSettings(name="paper_text"),
        "lineage": WipingSettings(name="lineage", unsafe_success="zero",
                                  joint_limit_margin=0.1, wipe_rule="proximity",
                                  wipe_reward=20.0, completion_bonus=50.0,
                                  contact_reward=0.001, pressing_reward=0.5,
                                  touch_threshold=1.0, pressure_max=100.0,
                                  force_penalty="over_max", force_weight=0.01,
                                  unsafe_penalty=20.0, unsafe_replaces=True,
                                  horizon_steps=1024),
    },
}
DEFAULT_SETTINGS = "paper_text"


def resolve_settings(task: str, settings=None) -> _Settings:
    """The settings object of ``task`` from a preset name (``paper_text``, ``lineage``), an
    instance, or a dict of fields (as a run's config stores them). None: ``paper_text``."""
    if task not in SETTINGS_CLASSES:
        raise ValueError(f"task {task!r} has no settings; tasks: {', '.join(SETTINGS_CLASSES)}")
    cls = SETTINGS_CLASSES[task]
    if settings is None:
        return PRESETS[task][DEFAULT_SETTINGS]
    if isinstance(settings, cls):
        return settings
    if isinstance(settings, _Settings):
        raise ValueError(f"settings for task {task!r} must be a {cls.__name__}, got "
                         f"{type(settings).__name__}")
    if isinstance(settings, str):
        try:
            return PRESETS[task][settings]
        except KeyError:
            raise ValueError(f"unknown task settings {settings!r}; choose one of "
                             f"{', '.join(PRESETS[task])} or pass a {cls.__name__}") from None
    if isinstance(settings, dict) and "base" in settings:
        return mixed_settings(task, settings)
    if isinstance(settings, dict):
        values = dict(settings)
        name = values.get("name")
        if name in PRESETS[task] and PRESETS[task][name].to_dict() == values:
            return PRESETS[task][name]
        try:
            return cls(**values)
        except TypeError as e:
            raise ValueError(f"bad {cls.__name__} {settings!r}: {e}; fields: "
                             f"{', '.join(f.name for f in fields(cls))}") from None
    raise ValueError(f"task settings are a preset name ({', '.join(PRESETS[task])}), a "
                     f"{cls.__name__} or a dict; got {type(settings).__name__}")


MIX_KEYS = ("base", "take", "fields")


def mixed_settings(task: str, spec: dict) -> _Settings:
    """One preset with some fields taken from another: ``{"base": "paper_text", "take":
    "lineage", "fields": ["start"]}`` is the paper_text door with the lineage start, named
    ``paper_text+lineage:start``. This is how the campaign's sensitivity runs (arm C, plan.toml)
    change one field group at a time; their configs store the resolved fields in full."""
    unknown = set(spec) - set(MIX_KEYS)
    missing = [k for k in MIX_KEYS if k not in spec]
    if unknown or missing:
        raise ValueError(f"mixed task settings take the keys {', '.join(MIX_KEYS)}; got "
                         f"{', '.join(sorted(spec))}")
    for key in ("base", "take"):
        if spec[key] not in PRESETS[task]:
            raise ValueError(f"mixed task settings: unknown {key} preset {spec[key]!r}; choose "
                             f"one of {', '.join(PRESETS[task])}")
    if isinstance(spec["fields"], str):
        raise ValueError(f"mixed task settings: fields is a list of field names, got the string "
                         f"{spec['fields']!r}")
    names = list(spec["fields"])
    cls = SETTINGS_CLASSES[task]
    valid = [f.name for f in fields(cls) if f.name != "name"]
    bad = [n for n in names if n not in valid]
    if not names or bad:
        what = "no fields given" if not names else "unknown field(s) " + ", ".join(bad)
        raise ValueError(f"mixed task settings: {what}; {cls.__name__} fields: "
                         f"{', '.join(valid)}")
    base, take = PRESETS[task][spec["base"]], PRESETS[task][spec["take"]]
    changes = {n: getattr(take, n) for n in names}
    return base.replace(name=f"{spec['base']}+{spec['take']}:{','.join(names)}", **changes)


__all__ = ["DoorSettings", "PathSettings", "WipingSettings", "PRESETS", "resolve_settings",
           "SETTINGS_CLASSES", "DEFAULT_SETTINGS", "mixed_settings"]
