"""Unroll a controller over a reference trajectory: the recurrent network in time, in rooms.

* :mod:`.records`: what a run leaves (the settling report, step records, the stacked rollout, the
  recorder, observer hooks);
* :mod:`.settle`: the insertion phase;
* :mod:`.network`: :class:`UnrolledNetwork`, the kinematic loop and what every loop shares;
* :mod:`.closed_loop`: the loop closed around a physics plant;
* :mod:`.safety`: the safety monitor and its flags; :mod:`.schedule`: adaptive Λ.
"""

from .closed_loop import ClosedLoop
from .network import UnrolledNetwork
from .records import PLANT_FIELDS, STACKED_FIELDS, Observer, Recorder, Rollout, SettleReport, StepRecord, _trial_list
from .safety import HELD, INCISION, LIMIT_PROXIMITY, LOST_TRACKING, SafetyMonitor
from .schedule import RCMWeightSchedule
from .settle import SettleOptions, settle

__all__ = [
    "HELD",
    "INCISION",
    "LIMIT_PROXIMITY",
    "LOST_TRACKING",
    "PLANT_FIELDS",
    "STACKED_FIELDS",
    "ClosedLoop",
    "Observer",
    "RCMWeightSchedule",
    "Recorder",
    "Rollout",
    "SafetyMonitor",
    "SettleOptions",
    "SettleReport",
    "StepRecord",
    "UnrolledNetwork",
    "_trial_list",
    "settle",
]
