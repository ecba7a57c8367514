"""OmniFormation, version 1: PettingZoo's three factories for the formation task.

    from formation_env import omni_formation_v1

    par = omni_formation_v1.parallel_env()  # the native parallel env (FormationParallelEnv)
    aec = omni_formation_v1.env()  # the AEC form, wrapped as PettingZoo's own envs are
    raw = omni_formation_v1.raw_env()  # the AEC form without wrappers

The package exposes the same three at top level (``formation_env.env()`` and so on) and registers
them as ``formation_env/OmniFormation-v1`` with ``pettingzoo.make("aec", ...)`` and
``pettingzoo.make("parallel", ...)`` (PettingZoo 1.27 and later), and the centralised single-agent view with
``gymnasium.make``. All take the keyword arguments of
:class:`formation_env.parallel.FormationParallelEnv`.

The AEC form is PettingZoo's ``parallel_to_aec`` of the parallel env: robots act in turn and the
step happens once every robot has acted, so the dynamics, rewards and observations are those of
the parallel env.

Version history:
    * v1: v0 with every numeric change made during v0 collected under a new version, so that a
      result quoted for ``OmniFormation-v1`` names one set of dynamics, rewards and metrics.
      Against the first v0: the reward's input term reads ``u_3 = omega - k_p(s) s_dot`` (the
      turn rate that makes ``theta_e_dot = u_3`` of eq. (9) exact) instead of ``omega - k_p u_o``,
      a change of about 1e-6 per step; a step from or to rest realises no turn of the direction of
      motion (``u_2`` of eq. (8) reads ``phi_dot = 0``; it compared the first direction with the
      heading at rest, and the first step carried most of an episode's input cost); an episode on
      an open path ends (truncation) when a virtual vehicle comes within one step of the path's
      end; and the metrics project each robot on its
      own branch of the path (the tracked projection stays inside its window at a reset and
      re-acquires the path when a nearer point exists). Observations and actions keep their
      layout and spaces, so a model trained on v0 still reads v1's observations.
    * v0: the paper's task (eq. (1)-(10)) with the named scenarios of ``formation_env.SCENARIOS``.
      Changes within v0 that left observations and dynamics as they were: flat ``infos``
      (``reward/state``, ``formation_error``, ...) instead of nested ``reward_terms``/``metrics``
      dicts; finite observation bounds (holding 0); the AEC form; the env's faults (off by
      default); the optional discrete action set (``action_type="discrete"``, continuous by
      default).
"""

from __future__ import annotations

from typing import Any

from gymnasium import spaces
from pettingzoo import AECEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from formation_env.parallel import FormationParallelEnv, parallel_env

__all__ = ["env", "raw_env", "parallel_env"]


def raw_env(**kwargs: Any) -> AECEnv:
    """The AEC form without wrappers (``parallel_to_aec_wrapper`` of :func:`parallel_env`)."""
    return parallel_to_aec_wrapper(FormationParallelEnv(**kwargs))


def env(**kwargs: Any) -> AECEnv:
    """The AEC form as PettingZoo's own envs ship it: continuous actions clipped to the box (with a
    warning), discrete ones (``action_type="discrete"``) asserted to be in the space, and the call
    order enforced."""
    aec = raw_env(**kwargs)
    if isinstance(aec.action_space(aec.possible_agents[0]), spaces.Discrete):
        aec = wrappers.AssertOutOfBoundsWrapper(aec)
    else:
        aec = wrappers.ClipOutOfBoundsWrapper(aec)
    return wrappers.OrderEnforcingWrapper(aec)
