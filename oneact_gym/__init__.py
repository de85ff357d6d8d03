"""oneact-gym: teach a robot arm a manipulation task from one demonstration.

Importing the package registers the gymnasium ids ``OneAct/Push-v0``, ``OneAct/PickAndPlace-v0``
and ``OneAct/Stack-v0``.
"""

from __future__ import annotations

from oneact_gym.demonstration import Demonstration, bundled_demo
from oneact_gym.envs import register_envs

__version__ = "0.1.0"
__all__ = ["Demonstration", "bundled_demo", "__version__"]

register_envs()
