"""Validation of the NMPC's options: :class:`Weights`, :class:`DistributedNMPC` and :class:`Network`.

Every check raises a ``ValueError`` naming the option and the expected value before anything is
built (a negative weight used to run and fail every solve; ``rk4_steps=0`` divided by zero).
Numbers may be numpy scalars; ``bool`` is not a number. The validators are those of the env
(:mod:`formation_env.core.model.validators`).
"""

from __future__ import annotations

from typing import Any

from formation_env.core.model.config_checks import MAX_WEIGHT  # the env's bound on cost weights, the NMPC's too
from formation_env.core.model.validators import integer, real, real_sequence

__all__ = ["check_weights", "check_sqp_options", "check_policy_options", "check_network", "MAX_HORIZON", "MAX_WEIGHT"]

MAX_GAIN = 1e3  # terminal-controller gains K of Sec. III-A
MAX_HORIZON = 100  # intervals; the NLP grows linearly and its construction takes seconds at 100
MAX_ITER = 10_000
HPIPM_MODES = ("speed_abs", "speed", "balance", "robust")  # the presets of HPIPM's interior-point method
MAX_RK4_STEPS = 100
MAX_WORKERS = 256
MAX_DELAY = 10_000  # control periods
SOLVER_NAMES = ("auto", "gauss-newton", "ipopt")
TERMINALS = ("lqr", "paper")  # the terminal ingredients of controllers.nmpc.terminal


def check_weights(w: Any) -> None:
    """Validate and normalise a frozen :class:`~controllers.nmpc.options.Weights` in place.

    Ranges: ``Q`` (5) and ``P`` (5) in ``[0, 1e6]``; ``R`` (4) in ``(0, 1e6]`` (``Q``, ``R``, ``W`` may be ``None``: the env's) (positive definite, as
    in the paper, so every problem is strictly convex in the inputs); ``K`` (4) in ``(0, 1e3]`` (the
    terminal controller ``u = -K x_e`` must be stabilising); ``W`` and ``terminal_region_weight``
    in ``[0, 1e6]``; ``kappa`` in ``(0, 1e6]``; ``terminal`` one of ``TERMINALS``.
    """

    def put(name: str, value: Any) -> None:
        object.__setattr__(w, name, value)

    if w.Q is not None:  # None: the env's state_weights (Weights.resolve)
        put("Q", real_sequence("Q", w.Q, 5, 0.0, MAX_WEIGHT))
    if w.R is not None:
        put("R", real_sequence("R", w.R, 4, 0.0, MAX_WEIGHT, open="lo"))
    put("P", real_sequence("P", w.P, 5, 0.0, MAX_WEIGHT))
    put("K", real_sequence("K", w.K, 4, 0.0, MAX_GAIN, open="lo"))
    if w.W is not None:
        put("W", real("W", w.W, 0.0, MAX_WEIGHT))
    put("kappa", real("kappa", w.kappa, 0.0, MAX_WEIGHT, open="lo"))
    put("terminal_region_weight", real("terminal_region_weight", w.terminal_region_weight, 0.0, MAX_WEIGHT))
    if w.terminal not in TERMINALS:
        raise ValueError(f"terminal: expected one of {TERMINALS}, got {w.terminal!r}")


def check_sqp_options(o: Any, qp_solvers: tuple[str, ...]) -> None:
    """Validate and normalise a frozen :class:`~controllers.nmpc.options.SqpOptions` in place."""

    def put(name: str, value: Any) -> None:
        object.__setattr__(o, name, value)

    if not (isinstance(o.qpsol, str) and o.qpsol in qp_solvers):
        raise ValueError(f"qpsol: expected one of {qp_solvers}, got {o.qpsol!r}")
    if not (isinstance(o.hpipm_mode, str) and o.hpipm_mode in HPIPM_MODES):
        raise ValueError(f"hpipm_mode: expected one of {HPIPM_MODES}, got {o.hpipm_mode!r}")
    if not isinstance(o.codegen, bool):
        raise ValueError(f"codegen: expected True or False, got {o.codegen!r}")
    put("max_iter", integer("max_iter", o.max_iter, 1, MAX_ITER))
    put("qp_max_iter", integer("qp_max_iter", o.qp_max_iter, 1, MAX_ITER))
    for name in ("tol_pr", "tol_du", "min_step_size", "hpipm_tol"):
        put(name, real(name, getattr(o, name), 0.0, 1.0, open="lo"))
    put("hessian_shift", real("hessian_shift", o.hessian_shift, 0.0, 1.0))


def check_policy_options(
    config: Any, horizon: Any, solver: Any, weights: Any, network: Any, max_iter: Any, rk4_steps: Any, workers: Any
) -> tuple[int, int, int, int]:
    """Check :class:`DistributedNMPC`'s options against the env's config.

    Returns:
        ``(horizon, max_iter, rk4_steps, workers)`` as Python ints.
    """
    from controllers.nmpc.network import Network
    from controllers.nmpc.options import Weights

    horizon = integer("horizon", horizon, 1, MAX_HORIZON)
    if not (isinstance(solver, str) and solver in SOLVER_NAMES):
        raise ValueError(f"solver: expected one of {SOLVER_NAMES}, got {solver!r}")
    if weights is not None and not isinstance(weights, Weights):
        raise ValueError(f"weights: expected a controllers.nmpc.Weights or None, got {type(weights).__name__}")
    if network is not None:
        if not isinstance(network, Network):
            raise ValueError(f"network: expected a controllers.nmpc.Network or None, got {type(network).__name__}")
        wanted = [sorted(n) for n in config.graph.neighbours]
        if [sorted(n) for n in network.neighbours] != wanted:
            raise ValueError(
                f"network: its neighbour lists {network.neighbours} differ from the env's formation graph {wanted}"
            )
    return (
        horizon,
        integer("max_iter", max_iter, 1, MAX_ITER),
        integer("rk4_steps", rk4_steps, 1, MAX_RK4_STEPS),
        integer("workers", workers, 0, MAX_WORKERS),
    )


def check_network(neighbours: Any, delay: Any, loss: Any) -> tuple[list[list[int]], int, float]:
    """Neighbour lists (robot indices, no self-links), ``delay`` in [0, 10000] periods, ``loss`` in [0, 1)."""
    if not isinstance(neighbours, (list, tuple)):
        raise ValueError(f"neighbours: expected a list of neighbour lists, got {type(neighbours).__name__}")
    n, lists = len(neighbours), []
    for i, nbrs in enumerate(neighbours):
        if not isinstance(nbrs, (list, tuple)):
            raise ValueError(f"neighbours[{i}]: expected a list of robot indices, got {nbrs!r}")
        row = [integer(f"neighbours[{i}] robot index", j, 0, n - 1) for j in nbrs]
        if i in row:
            raise ValueError(f"neighbours[{i}]: robot {i} cannot be its own neighbour")
        lists.append(row)
    delay = integer("delay", delay, 0, MAX_DELAY)
    loss = real("loss", loss, 0.0, 1.0, open="hi")
    return lists, delay, loss
