"""The farm simulator: pybullet world, TurtleBot3 Burger, 2-D LiDAR and the Gymnasium env.

Importing ``sim`` registers ``ugv/FarmNav-v2`` with Gymnasium (needs the ``sim`` extra:
``pip install 'ugv-stack[sim]'``), and the paper's two 2-D environments: ``ugv/FarmGrid-v0``
(:mod:`sim.grid`, the crop-field grid of its DQN experiments) and ``ugv/FarmPlane-v0``
(:mod:`sim.plane`, the continuous plane of its DDPG / TD3 experiments).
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

GRID_ENV_ID = "ugv/FarmGrid-v0"

if GRID_ENV_ID not in _gym.registry:
    _gym.register(id=GRID_ENV_ID, entry_point="sim.grid:FarmGridEnv")

PLANE_ENV_ID = "ugv/FarmPlane-v0"  # the paper's 2-D continuous plane (sim.plane)

if PLANE_ENV_ID not in _gym.registry:
    _gym.register(id=PLANE_ENV_ID, entry_point="sim.plane:FarmPlaneEnv")
