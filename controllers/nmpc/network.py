"""The communication network of Algorithm 1, step 1c: robots exchange assumed trajectories.

A separate, seeded component so that communication effects live here and not in the solver. By
default delivery is perfect and immediate, as in the paper; ``delay`` (whole control periods)
and ``loss`` (probability per message) model the paper's future work. A receiver always gets
the newest message that has arrived, stamped with the step it starts at, so a stale trajectory
can be shifted onto the current time grid (:func:`align`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.nmpc.checks import check_network
from formation_env.core import checks as formation_checks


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
        loss: probability that a message is dropped.
        seed: seed of the loss process. An explicit seed wins: every :meth:`reset` (and so every
            ``DistributedNMPC.reset(seed)``) then restarts the same loss sequence; with ``None``
            the seed passed to :meth:`reset` (the episode's) is used.
    """

    def __init__(self, neighbours: list[list[int]] | tuple, delay: int = 0, loss: float = 0.0, seed: int | None = None):
        neighbours, delay, loss = check_network(neighbours, delay, loss)
        self.seed = formation_checks.seed("seed", seed)
        if not (isinstance(delay, int) and delay >= 0):
            raise ValueError(f"delay: expected a non-negative integer number of control periods, got {delay!r}")
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss: expected a probability in [0, 1), got {loss!r}")
        self.neighbours = [list(n) for n in neighbours]
        self.delay, self.loss = delay, loss
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """Empty the network and restart the loss process (from the construction seed if one was given)."""
        episode = formation_checks.seed("seed", seed)
        seed = self.seed if self.seed is not None else episode
        self._rng = np.random.default_rng(seed)
        self._in_flight: list[tuple[int, int, Message]] = []  # (deliver_at, receiver, message)
        self._inbox: list[dict[int, Message]] = [{} for _ in self.neighbours]
        self.sent = 0
        self.dropped = 0

    def send(self, message: Message, now: int) -> None:
        """Broadcast ``message`` from its sender to each of its neighbours."""
        for j in self.neighbours[message.sender]:
            self.sent += 1
            if self.loss and self._rng.random() < self.loss:
                self.dropped += 1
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
