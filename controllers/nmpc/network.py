"""The communication network of Algorithm 1, step 1c: robots exchange assumed trajectories.

A separate, seeded component so that communication effects live here and not in the solver. By
default delivery is perfect and immediate, as in the paper. The paper's future work, all off by
default: ``delay`` (whole control periods), independent ``loss`` (probability per message),
bursts of loss (a Gilbert-Elliott channel, :class:`~controllers.nmpc.comm_faults.BurstChannel`) and
a time-varying topology (:class:`~controllers.nmpc.comm_faults.SwitchingTopology`). A receiver always
gets the newest message that has arrived, stamped with the step it starts at, so a stale
trajectory can be shifted onto the current time grid and extended at the reference speed
(:func:`align`, :meth:`Network.received`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.nmpc.checks import check_network
from controllers.nmpc.comm_faults import BurstChannel, SwitchingTopology
from formation_env.core.model import validators


@dataclass(frozen=True)
class Message:
    """An assumed trajectory ``s_hat`` sampled every ``dt`` from control step ``start`` on."""

    sender: int
    start: int
    s_hat: np.ndarray  # (H + 1,) arc lengths [m]


class Network:
    """Neighbour-to-neighbour delivery over the formation graph.

    Args:
        neighbours: ``neighbours[i]`` lists robot ``i``'s neighbours.
        delay: control periods between sending and delivery.
        loss: probability that a message is dropped, independently of all others.
        burst_loss: long-run share of time a link spends in a burst of loss (every message
            dropped), in ``[0, burst_length / (1 + burst_length)]``; see :class:`BurstChannel`.
        burst_length: mean length of a burst [messages], at least 1.
        edge_down: per-period probability that an edge of the graph is down (messages dropped
            both ways), with the rule of :class:`SwitchingTopology` that keeps the union graph of
            every ``max_down + 1`` periods connected.
        max_down: longest run of periods an edge stays down.
        seed: seed of the loss, burst and topology processes. An explicit seed wins: every
            :meth:`reset` (and so every ``DistributedNMPC.reset(seed)``) then restarts the same
            sequences; with ``None`` the seed passed to :meth:`reset` (the episode's) is used.

    Counters (since the last :meth:`reset`, all in :attr:`counters`): ``sent`` (messages, one per
    neighbour), ``dropped`` (all causes), ``dropped_loss``, ``dropped_burst``, ``dropped_topology``,
    ``bursts`` (good-to-bad transitions of the links), ``edges_down`` (edge-periods down),
    ``stale_uses`` (a neighbour's trajectory used older than one period, so partly extrapolated)
    and ``missing_uses`` (a neighbour with no message at all yet).
    """

    def __init__(
        self,
        neighbours: list[list[int]] | tuple,
        delay: int = 0,
        loss: float = 0.0,
        burst_loss: float = 0.0,
        burst_length: float = 1.0,
        edge_down: float = 0.0,
        max_down: int = 5,
        seed: int | None = None,
    ):
        neighbours, delay, loss = check_network(neighbours, delay, loss)
        self.seed = validators.seed("seed", seed)
        self.neighbours = [list(n) for n in neighbours]
        self.delay, self.loss = delay, loss
        self.bursts_model = BurstChannel(burst_loss, burst_length)
        self.topology = SwitchingTopology(self.neighbours, edge_down, max_down)
        self.reset(seed)

    @property
    def burst_loss(self) -> float:
        return self.bursts_model.burst_loss

    @property
    def edge_down(self) -> float:
        return self.topology.edge_down

    def reset(self, seed: int | None = None) -> None:
        """Empty the network and restart its random processes (from the construction seed if one was given)."""
        episode = validators.seed("seed", seed)
        seed = self.seed if self.seed is not None else episode
        self._rng = np.random.default_rng(seed)  # independent loss (its stream alone, as before bursts existed)
        burst, topo = np.random.SeedSequence(seed).spawn(2)
        self.bursts_model.reset(np.random.default_rng(burst))
        self.topology.reset(np.random.default_rng(topo))
        self._in_flight: list[tuple[int, int, Message]] = []  # (deliver_at, receiver, message)
        self._inbox: list[dict[int, Message]] = [{} for _ in self.neighbours]
        self.sent = self.dropped = self.dropped_loss = self.dropped_burst = self.dropped_topology = 0
        self.stale_uses = self.missing_uses = 0

    @property
    def counters(self) -> dict[str, int]:
        return {
            "sent": self.sent,
            "dropped": self.dropped,
            "dropped_loss": self.dropped_loss,
            "dropped_burst": self.dropped_burst,
            "dropped_topology": self.dropped_topology,
            "bursts": self.bursts_model.bursts,
            "edges_down": self.topology.edges_down,
            "stale_uses": self.stale_uses,
            "missing_uses": self.missing_uses,
        }

    def send(self, message: Message, now: int) -> None:
        """Broadcast ``message`` from its sender to each of its neighbours."""
        self.topology.advance(now)
        i = message.sender
        if not (self.loss or self.bursts_model.active or self.topology.active):  # a perfect network
            self.sent += len(self.neighbours[i])
            self._in_flight.extend((now + self.delay, j, message) for j in self.neighbours[i])
            return
        for j in self.neighbours[i]:
            self.sent += 1
            # every process is stepped for every message, so one fault does not shift another's sequence
            lost = bool(self.loss) and self._rng.random() < self.loss
            burst = self.bursts_model.drops(i, j)
            cut = self.topology.is_down(i, j)
            if lost or burst or cut:
                self.dropped += 1
                self.dropped_loss += lost
                self.dropped_burst += burst and not lost
                self.dropped_topology += cut and not (lost or burst)
                continue
            self._in_flight.append((now + self.delay, j, message))

    def deliver(self, now: int) -> None:
        """Move every message due by ``now`` into its receiver's inbox (newest wins)."""
        keep = []
        for due, j, msg in self._in_flight:
            if due <= now:
                old = self._inbox[j].get(msg.sender)
                if old is None or msg.start >= old.start:
                    self._inbox[j][msg.sender] = msg
            else:
                keep.append((due, j, msg))
        self._in_flight = keep

    def inbox(self, receiver: int) -> dict[int, Message]:
        """The newest message received from each neighbour so far."""
        return self._inbox[receiver]

    def received(self, receiver: int, now: int, horizon: int, step: float) -> dict[int, np.ndarray]:
        """Each neighbour's assumed trajectory on the grid of step ``now`` (``horizon + 1`` samples),
        extended at ``step`` [m per period] where stale (:func:`align`); counts stale and missing uses."""
        inbox, out = self._inbox[receiver], {}
        for j in self.neighbours[receiver]:
            msg = inbox.get(j)
            if msg is None:
                self.missing_uses += 1
                continue
            self.stale_uses += now > msg.start
            out[j] = align(msg, now, horizon, step)
        return out

    def describe(self) -> dict[str, Any]:
        """The fault settings, by name."""
        return {
            "delay": self.delay,
            "loss": self.loss,
            "burst_loss": self.burst_loss,
            "burst_length": self.bursts_model.burst_length,
            "edge_down": self.edge_down,
            "max_down": self.topology.max_down,
            "seed": self.seed,
        }


def align(message: Message, now: int, horizon: int, step: float) -> np.ndarray:
    """The part of ``message`` from step ``now`` on, ``horizon + 1`` samples.

    Where the message runs out (a stale message: delayed or the newest after losses), the
    neighbour's last planned arc length is extrapolated at the reference speed, ``step`` [m per
    period] = ``u_o dt``: the virtual vehicles move at ``s_dot ~ u_o`` along the path once the
    formation is reached, so this is what the receiver knows of where the neighbour is now. The
    gap between the message's last sample and ``now`` is extrapolated too (the neighbour is not
    held where its message ended).
    """
    shift = now - message.start
    s = message.s_hat
    if shift < 0:  # a message from the future cannot be received; treat it as starting now
        shift = 0
    out = s[shift : shift + horizon + 1]
    if len(out) < horizon + 1:
        last = len(s) - 1  # index of the last sample, taken at step message.start + last
        first = max(shift, last + 1) if len(out) == 0 else last + 1
        extra = s[-1] + step * (np.arange(first, shift + horizon + 1) - last)
        out = np.concatenate([out, extra])
    return out
