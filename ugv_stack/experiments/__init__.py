"""The paper's comparison experiments, reproduced as project commands (``ugv-stack paper``).

* Discrete (the paper's section "Experimentation - Discrete Action Spaces"): DQN, Double DQN and
  Dueling DQN on the paper's crop-field grids against A* and Dijkstra (``ugv-stack paper grid``).
* Continuous (section "Experimentation - Continuous Action Spaces"): DDPG against TD3 in the
  paper's 2-D plane with rectangular obstacles, three scenarios (``ugv-stack paper plane``).

The maps are the paper's, as data (``paper_layouts.json``, copied from the authors' public code
via ``../shared/reference``); :func:`layouts` loads them. Training code here imports torch and
is never imported by the onboard path.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

LAYOUTS_PATH = Path(__file__).with_name("paper_layouts.json")


@cache
def layouts() -> dict:
    """The paper's grid maps, 2-D layouts and hyperparameter tables (``paper_layouts.json``)."""
    return json.loads(LAYOUTS_PATH.read_text())
