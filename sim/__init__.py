"""The farm simulator: pybullet world, TurtleBot3 Burger, 2-D LiDAR and the Gymnasium env.

Importing ``sim`` registers ``ugv/FarmNav-v2`` with Gymnasium (needs the ``sim`` extra:
``pip install 'ugv-stack[sim]'``).
"""

from __future__ import annotations

try:
    import gymnasium as _gym
except ModuleNotFoundError as e:  # pragma: no cover - depends on the install
    raise ModuleNotFoundError(
        "the simulator needs the 'sim' extra: pip install 'ugv-stack[sim]'", name=e.name
    ) from e

ENV_ID = "ugv/FarmNav-v2"

if ENV_ID not in _gym.registry:
    _gym.register(id=ENV_ID, entry_point="sim.env:FarmNavEnv")
