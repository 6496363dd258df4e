"""The twin tasks: PickPlace (general), CueRecall (memory) and Conveyor (imagination)."""

from smolmem.sim.tasks.base import Task
from smolmem.sim.tasks.conveyor import Conveyor
from smolmem.sim.tasks.cue_recall import CueRecall
from smolmem.sim.tasks.pick_place import PickPlace

TASKS: dict[str, type[Task]] = {"PickPlace": PickPlace, "CueRecall": CueRecall, "Conveyor": Conveyor}

__all__ = ["TASKS", "Conveyor", "CueRecall", "PickPlace", "Task"]
