"""The SmolMem policy: backbone, action expert, memory bank, world model, and its LeRobot registration."""

from smolmem.policy import tokenizer  # noqa: F401  (registers the `smolmem_tokenizer` processor step)
from smolmem.policy.configuration_smolmem import SmolMemConfig

__all__ = ["SmolMemConfig"]
