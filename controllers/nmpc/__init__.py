"""The distributed NMPC of the paper (Sec. III): model, local problem, network, policy."""

from controllers.nmpc.network import Message, Network
from controllers.nmpc.policy import DistributedNMPC
from controllers.nmpc.problem import LocalProblem, Weights

__all__ = ["DistributedNMPC", "LocalProblem", "Message", "Network", "Weights"]
