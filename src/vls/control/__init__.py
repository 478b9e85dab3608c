"""Closed-loop control: adaptive guidance, Schmitt-trigger stage switching, stage managers."""

from vls.control.adaptive import AdaptiveStrength, adaptive_lambda
from vls.control.controller import ControllerConfig, VLSController
from vls.control.keypoints import KeypointSource, StateKeypoints
from vls.control.stages import Decision, OfflineStageManager, StageContext, StageManager
from vls.control.triggers import Event, SchmittTrigger, ThresholdTrigger

__all__ = [
    "AdaptiveStrength",
    "ControllerConfig",
    "Decision",
    "Event",
    "KeypointSource",
    "OfflineStageManager",
    "SchmittTrigger",
    "StageContext",
    "StageManager",
    "StateKeypoints",
    "ThresholdTrigger",
    "VLSController",
    "adaptive_lambda",
]
