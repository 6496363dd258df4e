"""Layout perception: a small CNN that sees, in a twin's first frame, where the named object and its goal are.

It predicts the twin's `environment_state` of kind "layout" (`smolmem/sim/tasks/base.py`) from the cameras and
the instruction, so a policy trained with `--policy.use_environment_state=true` runs on pixels alone. It is
trained on the twin's own renders, labelled by the simulator (`smolmem perception train`).
"""

from smolmem.perception.model import LayoutPerception, LayoutPerceptionConfig

__all__ = ["LayoutPerception", "LayoutPerceptionConfig"]
