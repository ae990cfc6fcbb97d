"""HULC (policy type ``hulc``): the Table-I baseline, sharing SPIL's encoder f_Φ.

Importing this package registers ``HULCConfig`` with LeRobot; LeRobot's factory finds ``HULCPolicy`` in
``modeling_hulc`` and ``make_hulc_pre_post_processors`` in ``processor_hulc`` by naming convention.
"""

from lerobot_spil import language  # noqa: F401  (registers the "spil_language_embedding" processor step)

from .configuration_hulc import HULCConfig

__all__ = ["HULCConfig"]
