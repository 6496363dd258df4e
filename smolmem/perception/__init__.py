"""Layout perception: a small CNN that sees, in an episode's first frame, where the named object and its goal are.

It predicts a layout in `ENVIRONMENT_STATE_NAMES` order (`smolmem/sim/tasks/base.py`) from the cameras and the
instruction, so a policy trained with `--policy.use_environment_state=true` runs on pixels alone. It learns
from the twin's own renders labelled by the simulator (an upper bound), or from a recording labelled by the
arm's own kinematics (`kinematic.py`: what a real arm's dataset holds); `attach.py` puts it inside a policy's
checkpoint (`smolmem perception label | train | attach`).
"""

__all__ = ["LayoutPerception", "LayoutPerceptionConfig"]


def __getattr__(name: str):
    # imported on first use: the CLI reads this package's settings (`tuned.py`) without loading torch
    if name in __all__:
        from smolmem.perception import model

        return getattr(model, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
