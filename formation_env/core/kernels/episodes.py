"""Compiled episode bookkeeping of a batch: autoresets, step counts, episode ends, rewards, observations.

A vector env steps every copy at once and resets, on the next step, the copies whose episode ended
(Gymnasium's ``NEXT_STEP`` autoreset). :class:`Episodes` holds what that needs per copy, and the
simulator's episode step (:meth:`formation_env.core.sim.FormationSim.step_episodes`) runs a whole vector
step in one compiled call: copy ``b`` either restarts from fresh draws of its own generator or
steps, then its counters, flags, rewards and ``float32`` observation are written.

The draws come from each copy's ``numpy.random.Generator`` itself: its PCG64 state is advanced in
place through numpy's ctypes interface of the bit generator (``next_double``, the function
``Generator.random`` calls per element), so a copy draws exactly the numbers a ``Generator.random``
call would, and the generator carries on from there in Python. (A Python call per restarting copy
would cost about 1.5 us, as much as stepping the copy.)
"""

from __future__ import annotations

import ctypes
from typing import NamedTuple

import numba
import numpy as np

from formation_env.core.model.layout import N_METRIC, N_TERM
from formation_env.core.runtime.jit import helper

# rows of the info block an episode step writes, ``(N_INFO, B, N)``: the reward terms, the termination
# penalty, the metrics, then the wheel speeds and the pose (3 rows each)
INFO_TERMS = 0
INFO_PENALTY = INFO_TERMS + N_TERM
INFO_METRICS = INFO_PENALTY + 1
INFO_WHEELS = INFO_METRICS + N_METRIC
INFO_POSE = INFO_WHEELS + 3
N_INFO = INFO_POSE + 3


class Episodes(NamedTuple):
    """Per-copy episode state of a batch ``(B, ...)`` and the pool's episode rules ``(P,)``, written in place."""

    restart: np.ndarray  # (B,) bool: the copy's episode ended; the next episode step restarts it
    rng_state: np.ndarray  # (B,) uint64: address of the copy's PCG64 state (``bit_generator.ctypes.state_address``)
    draws: np.ndarray  # (B, 4 N): the start draws of the copies restarted
    steps: np.ndarray  # (B,) int64: steps since the copy's reset
    terminated: np.ndarray  # (B,) bool
    truncated: np.ndarray  # (B,) bool
    penalty: np.ndarray  # (B,): the termination penalty where the last step terminated, else 0
    reward: np.ndarray  # (B, N): each robot's reward, the penalty included
    reward_sum: np.ndarray  # (B,): the sum over the robots, in robot order
    obs: np.ndarray  # (B, N, obs_dim) float32
    obs_out: np.ndarray  # (B, N, obs_dim) float32: the observation again, into an array the caller hands out
    info_out: np.ndarray  # (N_INFO, B, N): the info block (rows above), likewise
    scenario: np.ndarray  # (B,) int64: the pool entry each copy runs
    max_steps: np.ndarray  # (P,) int64
    termination_penalty: np.ndarray  # (P,)
    path_end: np.ndarray  # (P,): an open path's end for the virtual vehicles (inf on closed paths)


def idle_episodes(scenario: np.ndarray, path_end: np.ndarray) -> Episodes:
    """Episodes that a call other than an episode step passes: no copy's, only the copies' ``scenario``.

    Arrays of the episode step's types (so that one compiled kernel serves every call), empty but
    for ``scenario`` ``(B,)`` and the pool's ``path_end`` ``(P,)``.
    """
    n = np.zeros(0)
    return Episodes(
        np.zeros(0, dtype=np.bool_),
        np.zeros(0, dtype=np.uint64),
        np.zeros((0, 0)),
        np.zeros(0, dtype=np.int64),
        np.zeros(0, dtype=np.bool_),
        np.zeros(0, dtype=np.bool_),
        n,
        np.zeros((0, 0)),
        n,
        np.zeros((0, 0, 0), dtype=np.float32),
        np.zeros((0, 0, 0), dtype=np.float32),
        np.zeros((0, 0, 0)),
        scenario,
        np.zeros(len(path_end), dtype=np.int64),
        np.zeros(len(path_end)),
        path_end,
    )


# The address of PCG64's ``next_double`` in this process, passed to the kernel as an integer: numba
# types a ctypes function argument in ~3 us per call (as long as a single env's whole step), an
# integer in nanoseconds; and a compiled constant would be stale in the next process, which loads
# numpy elsewhere.
NEXT_DOUBLE = ctypes.cast(np.random.PCG64(0).ctypes.next_double, ctypes.c_void_p).value

if numba.config.DISABLE_JIT:
    _next_double_type = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_void_p)

    def call_next_double(address: int, state: int) -> float:
        return _next_double_type(address)(state)

else:
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def call_next_double(typingctx, address, state):
        """``next_double(state)`` of the bit generator function at ``address``: a draw of ``Generator.random``."""
        sig = types.float64(types.int64, types.uint64)

        def codegen(context, builder, signature, args):
            pointer = ir.IntType(8).as_pointer()
            function = builder.inttoptr(args[0], ir.FunctionType(ir.DoubleType(), [pointer]).as_pointer())
            return builder.call(function, [builder.inttoptr(args[1], pointer)])

        return sig, codegen


@helper
def draw_start(ep: Episodes, next_double: int, b: int) -> None:
    """Copy ``b``'s start draws into ``ep.draws[b]`` from its generator (``Generator.random``, element by element).

    ``next_double`` is :data:`NEXT_DOUBLE`, the address of the function that draws them.
    """
    for j in range(ep.draws.shape[1]):
        ep.draws[b, j] = call_next_double(next_double, ep.rng_state[b])


@helper
def finish_copy(ep: Episodes, state, out, b: int, restarted: bool) -> None:
    """Copy ``b``'s counters, episode ends, rewards, ``float32`` observation and info block after its step or restart.

    A restarted copy starts its episode: no step counted, reward 0, neither flag set. Otherwise, as
    a single env: truncated at ``max_steps`` or at an open path's end, the termination penalty
    subtracted from every robot's reward. ``state`` and ``out`` are the sim's ``State`` and ``Outputs``.
    """
    reward = out.reward
    n = reward.shape[1]
    if restarted:
        ep.steps[b] = 0
        ep.terminated[b] = False
        ep.truncated[b] = False
        ep.penalty[b] = 0.0
        for i in range(n):
            ep.reward[b, i] = 0.0
    else:
        c = ep.scenario[b]
        terminated = out.terminated[b]
        ep.steps[b] += 1
        truncated = ep.steps[b] >= ep.max_steps[c]
        if ep.path_end[c] != np.inf:
            for i in range(n):
                truncated = truncated or state.s[b, i] >= ep.path_end[c]
        penalty = ep.termination_penalty[c] * terminated
        ep.terminated[b] = terminated
        ep.truncated[b] = truncated
        ep.penalty[b] = penalty
        for i in range(n):
            ep.reward[b, i] = reward[b, i] - penalty
    total = ep.reward[b, 0]
    for i in range(1, n):
        total += ep.reward[b, i]
    ep.reward_sum[b] = total
    obs, info = out.obs, ep.info_out
    for i in range(n):
        for f in range(obs.shape[2]):
            value = np.float32(obs[b, i, f])
            ep.obs[b, i, f] = value
            ep.obs_out[b, i, f] = value
        for k in range(N_TERM):
            info[INFO_TERMS + k, b, i] = out.reward_terms[b, i, k]
        info[INFO_PENALTY, b, i] = ep.penalty[b]
        for k in range(N_METRIC):
            info[INFO_METRICS + k, b, i] = out.metrics[b, i, k]
        for k in range(3):
            info[INFO_WHEELS + k, b, i] = state.wheels[b, i, k]
            info[INFO_POSE + k, b, i] = state.pose[b, i, k]
    ep.restart[b] = ep.terminated[b] or ep.truncated[b]
