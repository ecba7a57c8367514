"""Controllers that drive the formation env through its own observation and action dicts."""

from controllers.base import Policy
from controllers.feedback import FeedbackGains, FeedbackPolicy
from controllers.nmpc import DistributedNMPC, Network, SqpOptions, UpdateSchedule, Weights, check_stability_conditions

__all__ = [
    "Policy",
    "FeedbackGains",
    "FeedbackPolicy",
    "DistributedNMPC",
    "Network",
    "SqpOptions",
    "UpdateSchedule",
    "Weights",
    "check_stability_conditions",
]
