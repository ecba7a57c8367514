"""The compiled step of a batch: one copy's reset, step or episode step, and the kernel over the copies a call names.

:func:`run_copy` is every call's per-copy work: restart the copy (:mod:`~formation_env.core.kernels.start`)
or advance it (:mod:`~formation_env.core.kernels.physics`), then :func:`observe_copy` writes its
outputs (projection, error states, observation, reward, metrics, termination), and an episode step
books the episode (:mod:`~formation_env.core.kernels.episodes`). :func:`run_copies` runs it over the
copies claimed from a shared counter (:mod:`formation_env.core.runtime.claims`), each on its
scenario's constants (:mod:`~formation_env.core.kernels.scenario_pool`).
:class:`formation_env.core.sim.FormationSim` calls it through :func:`entry_point`.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from formation_env.core.kernels.episodes import draw_start, finish_copy
from formation_env.core.kernels.error_state import error_state, realised_inputs, spacing_errors
from formation_env.core.kernels.metrics import write_metrics
from formation_env.core.kernels.observation import write_observation
from formation_env.core.kernels.physics import State, advance_copy, project
from formation_env.core.kernels.reward import write_reward
from formation_env.core.kernels.scenario_pool import actuation_of, path_of, start_of, task_of
from formation_env.core.kernels.start import restart_copy, start_copy
from formation_env.core.kernels.task import Outputs, Task
from formation_env.core.model.path_tables import PathTables, lookup
from formation_env.core.runtime.claims import claims_for, next_range
from formation_env.core.runtime.jit import inline, kernel

__all__ = [
    "EPISODE",
    "NO_ACTIONS",
    "OBSERVE",
    "START",
    "STEP",
    "entry_point",
    "observe_copy",
    "run_copies",
    "run_copy",
    "starts_from_draws",
]

# what run_copy does with a copy: step it; observe a state set from Python (a reset to given poses);
# start it from a row of draws; or an episode step (restart it from its generator if its episode
# ended, else step it, then book-keep: :mod:`formation_env.core.kernels.episodes`)
STEP, OBSERVE, START, EPISODE = range(4)

NO_ACTIONS = np.zeros((0, 0, 4))  # the actions of calls that step no copy (typed as a step's)


@inline
def observe_copy(state: State, path: PathTables, task: Task, out: Outputs, first: bool, b: int) -> None:
    """Observation, stage-cost terms (eq. (10)) and reward, metrics and termination of copy ``b``, in place.

    ``first``: a reset (no previous step: no realised inputs, and the projection searched from the
    virtual vehicle). Each robot's previous ``phi`` and ``eta`` are read before they are overwritten.

    The writers of the observation, reward and metrics are inlined here (``inline``): called as helpers,
    passing the state's, path's and task's named tuples per robot (and a spacing error's per slot),
    they made a step of 64 copies take about 5x as long (measured: ~320-400 us against ~60 us on 2
    cores).
    """
    out.terminated[b] = False
    project(state, path, b, first)
    for i in range(state.pose.shape[1]):
        x, y, th = state.pose[b, i, 0], state.pose[b, i, 1], state.pose[b, i, 2]
        u, v, omega = state.twist[b, i, 0], state.twist[b, i, 1], state.twist[b, i, 2]
        qi = task.q[i]
        xp, yp, thp, kp = lookup(path, state.s[b, i])
        x_e, y_e, phi_e, theta_e, u_f, phi, dx, dy = error_state(x, y, th, u, v, xp, yp, thp, qi)
        scale = 1.0 - kp * qi  # eq. (4): dl/ds
        u_r = task.speed * scale  # eq. (2)
        eta = u_f - u_r
        write_observation(state, path, task, b, i, out.obs, x_e, y_e, phi_e, theta_e, eta, u_r, kp)
        if first:
            u1 = u2 = u3 = u4 = 0.0
        else:
            u1, u2, u3, u4 = realised_inputs(
                u_f, phi_e, phi, state.phi[b, i], omega, eta, state.eta[b, i], kp, scale, state.s_dot[b, i], task.dt
            )
        spacing_sq, spacing_max = spacing_errors(state, path, task, b, i)
        write_reward(
            task, b, i, out.reward_terms, out.reward, x_e, y_e, phi_e, theta_e, eta, u1, u2, u3, u4, spacing_sq
        )
        write_metrics(state, path, task, b, i, u_f, spacing_max, out.metrics)
        state.phi[b, i] = phi
        state.eta[b, i] = eta
        if dx * dx + dy * dy > task.max_error * task.max_error:  # termination: strayed from the reference point
            out.terminated[b] = True


@inline
def run_copy(mode, k, b, ep, next_double, start, state, act, path, task, out, actions, first, fractions, u) -> None:
    """Copy ``b`` (the ``k``-th named by the call) on its scenario's constants, as ``mode`` says.

    A step applies ``first`` for ``fractions[b] dt`` (computation latency), then ``actions`` for
    the rest of the period.
    """
    restarted = mode != STEP
    if mode == EPISODE:
        restarted = ep.restart[b]
        if restarted:
            draw_start(ep, next_double, b)
            restart_copy(start, path, ep.draws, b, state, b)
    elif mode == START:
        restart_copy(start, path, u, k, state, b)
    if not restarted:
        f = fractions[b]
        if f > 0.0:
            advance_copy(state, act, path, first, b, f * act.dt)
        advance_copy(state, act, path, actions, b, (1.0 - f) * act.dt)
    observe_copy(state, path, task, out, restarted, b)
    if mode == EPISODE:
        finish_copy(ep, state, out, b, restarted)


@kernel
def run_copies(
    claims, mode, copies, actions, first, fractions, u, next_double, ep, starts, state, acts, paths, tasks, out
):
    """:func:`run_copy` of the copies ``copies[k]``, ``k`` claimed from ``claims`` (:mod:`formation_env.core.runtime.claims`).

    ``ep``, ``starts``, ``state``, ``acts``, ``paths``, ``tasks`` and ``out`` are the named tuples
    :class:`Episodes`, and the pool's :class:`Start`, :class:`State`, :class:`Actuation`,
    :class:`PathStack`, :class:`Task` and :class:`Outputs`.
    """
    lo, hi = next_range(claims, 0, 0)
    while lo < hi:
        for k in range(lo, hi):
            b = copies[k]
            c = ep.scenario[b]
            run_copy(
                mode,
                k,
                b,
                ep,
                next_double,
                start_of(starts, c),
                state,
                actuation_of(acts, c),
                path_of(paths, c),
                task_of(tasks, c),
                out,
                actions,
                first,
                fractions,
                u,
            )
        lo, hi = next_range(claims, lo, hi)


@kernel
def starts_from_draws(u, s, pose, scenario, starts, stack):
    """``s[k]`` and ``pose[k]`` from the draws ``u[k]`` on scenario ``scenario[k]``, for every row ``k``."""
    for k in range(u.shape[0]):
        c = scenario[k]
        start_copy(start_of(starts, c), path_of(stack, c), u, k, s, pose, k)


def entry_point(tuples: tuple) -> Any:
    """:func:`run_copies`' compiled function for the named tuples ``tuples`` and the per-call arguments' types.

    Compiled (or loaded from the disk cache) on first use; a callable taking :func:`run_copies`'
    arguments. Plain Python with ``NUMBA_DISABLE_JIT=1``.
    """
    if numba.config.DISABLE_JIT:
        return run_copies
    claims = claims_for(0, 1)
    fixed = (claims, STEP, np.zeros(0, dtype=np.int64), NO_ACTIONS, NO_ACTIONS, np.zeros(0), np.zeros((0, 1)), 0)
    signature = tuple(run_copies.typeof_pyval(a) for a in (*fixed, *tuples))
    if signature not in run_copies.overloads:
        run_copies.compile(signature)
    return run_copies.overloads[signature].entry_point
