"""The composer environment of the controlled tasks, whose physics substep is the controller's.

composer steps the physics with ``mj_step`` and reads observables through an updater that scans
every observable at every substep. The VICES loop needs a controller between ``mj_step1`` and
``mj_step2`` at every 2 ms substep, and runs a whole control step as one compiled call where it
can. composer offers no public hook for either, so :class:`ControlledEnvironment` overrides two
of its private methods, both kept here and nowhere else:

* ``composer.Environment._substep(action)``: composer's physics step inside ``step`` (it calls
  the ``before_substep`` / ``after_substep`` hooks and ``physics.step()``); ours calls the
  task's :meth:`~vicesbook.tasks.base.ControlledTask.control_substep` (the reference loop) or,
  at the first substep, its compiled :meth:`~vicesbook.tasks.base.ControlledTask.control_period`
  and only counts the others;
* ``composer.Environment._make_observation_updater()``: returns :class:`_Updater`, composer's
  updater minus its per-substep scan (it reads composer's ``_step_counter`` and
  ``_enabled_list``, and advances the counter where it skips).

And where the step runs compiled, :meth:`ControlledEnvironment.step` runs composer's
``Environment.step`` body itself (:meth:`ControlledEnvironment._compiled_step`): the same hooks,
updates, reward, discount and termination in the same order, without the loop over 25 substeps
of which 24 would only count. It reads composer's ``_hooks``, ``_physics_proxy``,
``_random_state``, ``_observation_updater``, ``_n_sub_steps``, ``_time_limit``,
``_reset_next_step`` and ``_raise_exception_on_physics_error``.

Both were checked against dm-control 1.0.52 (``environment.txt`` pins it); the tests of
``tests/test_period.py`` and ``tests/test_tasks.py`` fail if composer changes either contract.
"""

from __future__ import annotations

import dm_env
from absl import logging
from dm_control import composer
from dm_control.composer import observation
from dm_control.rl import control
from dm_control.composer.environment import ObservationPadding

from vicesbook.tasks.base import ControlledTask


class ControlledEnvironment(composer.Environment):
    """A composer environment whose physics substep is the controller's split ``mj_step``.

    Where it can (:attr:`uses_compiled_period`), the whole control step runs as one compiled call
    at composer's first substep (:meth:`ControlledTask.control_period`), the other substeps only
    count; elsewhere each substep is :meth:`ControlledTask.control_substep`, the reference.

    Divergence raises ``PhysicsError`` inside the substep; with
    ``raise_exception_on_physics_error=False`` (the default here) composer ends the episode with
    discount 0, ``task.meters.diverged`` records it, and :meth:`step` replaces composer's reward 0
    by ``-task.divergence_penalty()`` (term ``diverged``) and sets the episode's success to 0.
    """

    def __init__(self, task: ControlledTask, random_state=None, **kwargs) -> None:
        kwargs.setdefault("raise_exception_on_physics_error", False)
        kwargs.setdefault("strip_singleton_obs_buffer_dim", True)
        # all randomisation goes through physics.bind(...): no need to recompile the MJCF
        # (0.2 s) at every reset, composer's default
        kwargs.setdefault("recompile_mjcf_every_episode", False)
        super().__init__(task, time_limit=task.time_limit, random_state=random_state, **kwargs)
        self._substep_index = 0
        self._extra_substep_hooks = False
        self._substep_hooks = self._has_substep_hooks()
        self._compiled_wanted = True
        self._compiled_now = False

    def _has_substep_hooks(self) -> bool:
        """Whether an entity or the task acts between physics substeps (then the reference loop
        runs, which calls those hooks; the compiled period cannot)."""
        task = self._task
        if self._extra_substep_hooks or any(
                getattr(type(task), h) is not getattr(composer.Task, h)
                for h in ("before_substep", "after_substep")):
            return True
        return any(getattr(type(e), h) is not getattr(composer.Entity, h)
                   for e in task.root_entity.iter_entities()
                   for h in ("before_substep", "after_substep"))

    def add_extra_hook(self, hook_name, hook_callable):
        if hook_name in ("before_substep", "after_substep"):
            self._extra_substep_hooks = self._substep_hooks = True
        super().add_extra_hook(hook_name, hook_callable)

    def reset(self):
        self._substep_hooks = self._has_substep_hooks()  # entities may have been attached since
        return super().reset()

    @property
    def uses_compiled_period(self) -> bool:
        """True when each control step runs as one compiled period (see
        :meth:`ControlledTask.control_period`), False on the reference loop (``control_substep``
        per physics step). Set it to False to step through the reference loop with the same
        laws. The compiled period applies where the action space's backend is ``compiled``, no
        hook acts between substeps, every observable is read at the end of the step only (no
        delay, buffer or other interval, as configured at the last reset: composer applies an
        observable's configuration at resets), the control step has the controller's substeps,
        and the task defines no per-substep code the kernel does not know of (see
        :attr:`ControlledTask.compiled_period`)."""
        task = self._task
        return (self._compiled_wanted and not self._substep_hooks
                and task.compiled_period is not None
                and self._n_sub_steps == task.controller.n_substeps
                and self._observation_updater.end_of_step_only)

    @uses_compiled_period.setter
    def uses_compiled_period(self, value: bool) -> None:
        self._compiled_wanted = bool(value)

    def _make_observation_updater(self):
        return _Updater(self._task.observables, self._task.physics_steps_per_control_step,
                        self._strip_singleton_obs_buffer_dim,
                        self._delayed_observation_padding == ObservationPadding.INITIAL_VALUE)

    def step(self, action):
        self._substep_index = 0
        task = self._task
        # the step runs compiled where it may, and while MuJoCo's arena has room (a C error
        # inside the kernel would end the process; on the reference loop it raises)
        self._compiled_now = self.uses_compiled_period and task.compiled_period.has_headroom()
        diverged_before = task.meters.diverged
        if self._compiled_now and not self._reset_next_step:
            timestep = self._compiled_step(action)
        else:
            timestep = super().step(action)
        if task.meters.diverged and not diverged_before:
            # composer ended the episode with reward 0 and discount 0: charge the penalty instead
            penalty = task.divergence_penalty()
            task.meters.success = 0.0
            task.last_reward_terms = {"diverged": -penalty}
            timestep = timestep._replace(reward=-penalty)
        return timestep

    def _compiled_step(self, action):
        """composer's ``Environment.step`` (dm-control 1.0.52) for a compiled control step: the
        period is one call, the updater advances past the n - 1 substeps where nothing is due
        at once, and the divergence the period found is raised where composer's loop would."""
        task, updater = self._task, self._observation_updater
        self._hooks.before_step(self._physics_proxy, action, self._random_state)
        updater.prepare_for_next_control_step()
        try:
            task.control_period(self._physics)
            updater.advance(self._n_sub_steps - 1)
            task.end_period()
            physics_is_divergent = False
        except control.PhysicsError as e:
            if self._raise_exception_on_physics_error:
                raise
            logging.warning(e)
            physics_is_divergent = True
        self._hooks.after_step(self._physics_proxy, self._random_state)
        updater.update()
        if physics_is_divergent:
            reward, discount, terminating = 0.0, 0.0, True
        else:
            reward = task.get_reward(self._physics_proxy)
            discount = task.get_discount(self._physics_proxy)
            terminating = (task.should_terminate_episode(self._physics_proxy)
                           or self._physics.time() >= self._time_limit)
        obs = updater.get_observation()
        if not terminating:
            return dm_env.TimeStep(dm_env.StepType.MID, reward, discount, obs)
        self._reset_next_step = True
        return dm_env.TimeStep(dm_env.StepType.LAST, reward, discount, obs)

    def _substep(self, action) -> None:
        k = self._substep_index
        self._substep_index = k + 1
        if self._compiled_now:
            if k == 0:
                self._task.control_period(self._physics)
            if k == self._n_sub_steps - 1:
                self._task.end_period()
            return
        self._hooks.before_substep(self._physics_proxy, action, self._random_state)
        self._task.control_substep(self._physics, k)
        self._hooks.after_substep(self._physics_proxy, self._random_state)


class _Updater(observation.Updater):
    """composer's observation updater, minus its scan of every observable at every substep: it
    evaluates the same observables at the same substeps, and between two due updates only counts
    (24 of a control step's 25 calls evaluate nothing with one-sample buffers)."""

    _next_due = None
    end_of_step_only = True  # every enabled observable is read at a step's last substep only

    def reset(self, physics, random_state):
        super().reset(physics, random_state)
        self.end_of_step_only = all(
            e.update_interval == observation.updater.DEFAULT_UPDATE_INTERVAL
            and e.delay == observation.updater.DEFAULT_DELAY and e.buffer_size == 1
            for e in self._enabled_list)

    def prepare_for_next_control_step(self):
        super().prepare_for_next_control_step()
        self._schedule_next()

    def _schedule_next(self) -> None:
        due = [e.update_schedule[0][0] for e in self._enabled_list if e.update_schedule]
        self._next_due = min(due) if due else None

    def update(self):
        if self._next_due is None or self._step_counter + 1 >= self._next_due:
            super().update()
            self._schedule_next()
        else:
            self._step_counter += 1

    def advance(self, n: int) -> None:
        """``n`` calls of :meth:`update`: at once where none of them has an observable due."""
        if self._next_due is not None and self._step_counter + n < self._next_due:
            self._step_counter += n
        else:
            for _ in range(n):
                self.update()
