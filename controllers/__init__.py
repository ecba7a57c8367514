"""Controllers that drive the formation env through its own observation and action dicts."""

from controllers.base import Policy
from controllers.feedback import FeedbackGains, FeedbackPolicy

__all__ = ["Policy", "FeedbackGains", "FeedbackPolicy"]
