"""Pouring controllers and their evaluation."""

from .base import CallablePolicy, Policy
from .scripted import PoseOnlyPourer, PourerConfig, VisualServoPourer

__all__ = ["CallablePolicy", "Policy", "PoseOnlyPourer", "PourerConfig", "VisualServoPourer"]
