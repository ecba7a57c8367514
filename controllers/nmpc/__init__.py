"""The distributed NMPC of the paper (Sec. III): model, local problem, network, policy."""

from controllers.nmpc.comm_faults import UpdateSchedule
from controllers.nmpc.network import Message, Network
from controllers.nmpc.options import SqpOptions, Weights
from controllers.nmpc.policy import DistributedNMPC
from controllers.nmpc.problem import LocalProblem
from controllers.nmpc.stability import StabilityReport, check_stability_conditions

__all__ = [
    "DistributedNMPC",
    "LocalProblem",
    "Message",
    "Network",
    "SqpOptions",
    "StabilityReport",
    "UpdateSchedule",
    "Weights",
    "check_stability_conditions",
]
