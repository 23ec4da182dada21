"""Gaps remembered from one vectorised call are the ones gap_from computes alone."""

import numpy as np

from ugv_stack.messages import Pose2D
from ugv_stack.perception.tracker import Track
from ugv_stack.runtime import EVADE_CANDIDATES
from ugv_stack.safety.supervisor import SafetySupervisor


def test_remembered_gaps_equal_fresh_ones():
    people = [
        Track(
            1, np.array([3.0, 2.0]), np.array([-0.9, 0.1]), np.eye(4) * 0.02, True, 2, 10, 9, 10.0
        ),
        Track(
            2, np.array([1.0, 3.5]), np.array([0.2, -1.0]), np.eye(4) * 0.01, True, 2, 10, 9, 10.0
        ),
    ]
    pose = Pose2D(1.2, 2.1, 0.4)
    primed, fresh = SafetySupervisor(), SafetySupervisor()
    pred_p = primed.predict_people(people, 10.0, 3.0)
    pred_f = fresh.predict_people(people, 10.0, 3.0)
    for h in (3.0, None):
        mins = primed.gaps_from(pred_p, EVADE_CANDIDATES, pose, h, remember=True)
        for (v, w), m in zip(EVADE_CANDIDATES.tolist(), mins, strict=True):
            gap, who = primed.gap_from(pred_p, v, w, pose, h)  # from the memo
            gap_f, who_f = fresh.gap_from(pred_f, v, w, pose, h)  # computed alone
            assert gap == gap_f == m  # exactly: the same arithmetic
            assert who.id == who_f.id
    assert len(primed._gap_memo) == 2 * len(EVADE_CANDIDATES)
