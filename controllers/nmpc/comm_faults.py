"""Communication and timing faults of the distributed NMPC that the paper leaves as future work.

All are off by default, seeded (from the policy's reset seed unless an explicit seed is given) and
counted. :class:`~controllers.nmpc.network.Network` uses the two channel models here; the policy
uses the :class:`UpdateSchedule`.

- :class:`BurstChannel`: bursts of loss, a two-state Gilbert-Elliott channel per directed link.
- :class:`SwitchingTopology`: edges of the formation graph switching off and on at random, with
  a rule that keeps the union graph over every window of ``max_down + 1`` periods connected.
- :class:`UpdateSchedule`: asynchronous updates: robots on their own periods, updates that
  overrun their period and are skipped, and clock jitter (an update's measurement is older than
  the period's grid by up to ``jitter`` periods).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_env.core.model import validators

__all__ = ["BurstChannel", "SwitchingTopology", "UpdateSchedule"]

MAX_PERIOD = 1000  # [control periods]


class BurstChannel:
    """Bursts of loss: a Gilbert-Elliott channel on every directed link, stepped once per message.

    A link is *good* (messages are subject only to the network's independent ``loss``) or *bad*
    (every message is dropped). It leaves the bad state with probability ``1 / burst_length`` per
    message, so bursts last ``burst_length`` messages on average (geometrically distributed), and
    enters it with the probability that makes ``burst_loss`` the long-run share of time spent in
    bursts: ``p_gb = burst_loss / (1 - burst_loss) / burst_length``.

    Args:
        burst_loss: stationary probability of the bad state, in ``[0, burst_length / (1 + burst_length)]``
            (so that ``p_gb <= 1``); 0 turns bursts off.
        burst_length: mean burst length [messages], at least 1.
    """

    def __init__(self, burst_loss: Any = 0.0, burst_length: Any = 1.0):
        self.burst_length = validators.real("burst_length", burst_length, 1.0, 1e6)
        hi = self.burst_length / (1.0 + self.burst_length)
        self.burst_loss = validators.real("burst_loss", burst_loss, 0.0, hi)
        self.p_bg = 1.0 / self.burst_length
        self.p_gb = self.burst_loss / (1.0 - self.burst_loss) / self.burst_length if self.burst_loss else 0.0
        self.reset(np.random.default_rng(0))

    @property
    def active(self) -> bool:
        return self.burst_loss > 0.0

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._bad: dict[tuple[int, int], bool] = {}
        self.bursts = 0  # good -> bad transitions

    def drops(self, sender: int, receiver: int) -> bool:
        """Step the link ``sender -> receiver`` by one message; True if the message is lost to a burst."""
        if not self.active:
            return False
        bad = self._bad.get((sender, receiver), False)
        u = self._rng.random()
        if bad:
            bad = u >= self.p_bg
        else:
            bad = u < self.p_gb
            self.bursts += bad
        self._bad[(sender, receiver)] = bad
        return bad


class SwitchingTopology:
    """A time-varying network: each edge of the formation graph is down with probability ``edge_down``.

    The rule, drawn once per control period: every edge is down independently with probability
    ``edge_down``, except (a) an edge that has been down for ``max_down`` periods in a row comes
    back up, and (b) if every edge of the graph's spanning tree (breadth-first from robot 0) would
    be down at once, one of them, chosen at random, stays up. Rule (a) puts every edge in the union
    graph of any ``max_down + 1`` consecutive periods, so that union is the whole (connected)
    formation graph: the joint-connectivity assumption of consensus under switching topologies.
    A down edge drops the messages both ways.

    Args:
        neighbours: the formation graph's neighbour lists.
        edge_down: per-period probability that an edge is down, in ``[0, 1)``.
        max_down: longest run of periods an edge may stay down, 1 to 1000.
    """

    def __init__(self, neighbours: list[list[int]], edge_down: Any = 0.0, max_down: Any = 5):
        self.edge_down = validators.real("edge_down", edge_down, 0.0, 1.0, open="hi")
        self.max_down = validators.integer("max_down", max_down, 1, MAX_PERIOD)
        self.edges = sorted({(min(i, j), max(i, j)) for i, n in enumerate(neighbours) for j in n})
        self.tree = self._spanning_tree(neighbours)
        self.reset(np.random.default_rng(0))

    @staticmethod
    def _spanning_tree(neighbours: list[list[int]]) -> list[tuple[int, int]]:
        seen, queue, tree = {0}, [0], []
        while queue:
            i = queue.pop(0)
            for j in neighbours[i] if neighbours else []:
                if j not in seen:
                    seen.add(j)
                    queue.append(j)
                    tree.append((min(i, j), max(i, j)))
        return tree

    @property
    def active(self) -> bool:
        return self.edge_down > 0.0 and bool(self.edges)

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._run = {e: 0 for e in self.edges}  # periods each edge has been down in a row
        self._down: set[tuple[int, int]] = set()
        self._step: int | None = None
        self.edges_down = 0  # edge-periods down

    def advance(self, now: int) -> None:
        """Draw the edges that are down during period ``now`` (once per period)."""
        if not self.active or self._step == now:
            return
        self._step = now
        down = {e for e in self.edges if self._run[e] < self.max_down and self._rng.random() < self.edge_down}
        if self.tree and all(e in down for e in self.tree):
            down.discard(self.tree[int(self._rng.integers(len(self.tree)))])
        for e in self.edges:
            self._run[e] = self._run[e] + 1 if e in down else 0
        self._down = down
        self.edges_down += len(down)

    def is_down(self, i: int, j: int) -> bool:
        return (min(i, j), max(i, j)) in self._down


class UpdateSchedule:
    """When each robot updates (solves its problem and sends its assumed trajectory).

    Between its updates a robot applies the next node of its last plan (its assumed trajectory,
    shifted, from its current measurement, as on a solver failure) and sends nothing, so its
    neighbours extrapolate its last message (:func:`~controllers.nmpc.network.align`).

    - ``update_every``: robot ``i`` updates at periods ``k = 0, m_i, 2 m_i, ...`` (one number for
      all robots, or one per robot): robots on their own periods, multiples of the env's ``dt``.
    - ``skip``: probability that a due update overruns its period and is skipped.
    - ``jitter`` (periods, in ``[0, 1)``): robot clocks are not aligned with the env's grid: an update
      at period ``k`` measures ``a ~ U(0, jitter)`` periods before ``t_k``, a measurement modelled
      by interpolating the robot's last two observations, ``z = z_k - a (z_k - z_{k-1})`` (angles
      and the arc length along the path unwrapped). Its result takes effect at ``t_k`` as before,
      so jitter up to half a period makes a robot act on a measurement up to half a period old.
      With ``compensate`` (the default) the robot knows its measurement's time stamp and the input
      it applied, and predicts the measurement forward by its age along its last plan's first
      interval, as a real-time MPC compensates a known latency; ``compensate=False`` uses the
      old measurement as it is.

    Args:
        update_every: periods between a robot's updates (int, or a sequence with one per robot).
        skip: probability an update is skipped, in ``[0, 1)``.
        jitter: largest age of a measurement [periods], in ``[0, 1)``.
        compensate: predict an aged measurement forward along the robot's last plan.
        seed: seed of the skip and jitter draws; ``None``: the policy's reset seed.
    """

    def __init__(
        self,
        update_every: Any = 1,
        skip: Any = 0.0,
        jitter: Any = 0.0,
        compensate: bool = True,
        seed: int | None = None,
    ):
        if isinstance(update_every, (list, tuple, np.ndarray)):
            self.update_every: int | tuple[int, ...] = tuple(
                validators.integer(f"update_every[{i}]", m, 1, MAX_PERIOD) for i, m in enumerate(update_every)
            )
        else:
            self.update_every = validators.integer("update_every", update_every, 1, MAX_PERIOD)
        self.skip = validators.real("skip", skip, 0.0, 1.0, open="hi")
        self.jitter = validators.real("jitter", jitter, 0.0, 1.0, open="hi")
        if not isinstance(compensate, bool):
            raise ValueError(f"compensate: expected True or False, got {compensate!r}")
        self.compensate = compensate
        self.seed = validators.seed("seed", seed)
        self.reset(None)

    def period(self, robot: int) -> int:
        m = self.update_every
        if isinstance(m, tuple):
            if robot >= len(m):
                raise ValueError(f"update_every: expected one period per robot, got {len(m)} for robot {robot}")
            return m[robot]
        return m

    def reset(self, seed: int | None) -> None:
        seed = self.seed if self.seed is not None else validators.seed("seed", seed)
        self._rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        self.skipped = 0  # due updates skipped (overruns)
        self.idle = 0  # periods between a robot's own updates

    def updates(self, robot: int, k: int) -> str:
        """What ``robot`` does at period ``k``: ``"update"``, ``"idle"`` (between its own periods) or
        ``"skip"`` (a due update that overran); the first period always updates (initialisation)."""
        if k == 0:
            return "update"
        if k % self.period(robot):
            self.idle += 1
            return "idle"
        if self.skip and self._rng.random() < self.skip:
            self.skipped += 1
            return "skip"
        return "update"

    def age(self) -> float:
        """This update's measurement age [periods], ``U(0, jitter)``."""
        return float(self._rng.uniform(0.0, self.jitter)) if self.jitter else 0.0
