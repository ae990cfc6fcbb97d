"""SPIL stage 2 (policy type ``spil``): imitation learning with base skill priors.

Importing this package registers ``SPILConfig`` with LeRobot; LeRobot's factory finds ``SPILPolicy`` in
``modeling_spil`` and ``make_spil_pre_post_processors`` in ``processor_spil`` by naming convention.
"""

from lerobot_spil import language  # noqa: F401  (registers the "spil_language_embedding" processor step)

from .configuration_spil import SPILConfig

__all__ = ["SPILConfig"]
