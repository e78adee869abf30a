"""constant_features.py counts, for the episodes in which red fell, the highest stage reached before the fall."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))

import constant_features  # noqa: E402


def test_stage_before_fall_reads_the_stage_up_to_the_first_fall_only():
    # [steps, episodes]: 0 falls at step 3 after reaching 2, falls again later; 1 stacks (4), then falls off at
    # step 3 and its stage drops; 2 never falls; 3 starts down; 4 falls at step 1, before which it reached 1
    stage = np.array([[0, 2, 1, 0, 1],
                      [1, 4, 2, 0, 3],
                      [2, 4, 4, 0, 3],
                      [0, 0, 4, 1, 4],
                      [3, 0, 4, 0, 4]])
    fallen = np.array([[0, 0, 0, 1, 0],
                       [0, 0, 0, 1, 1],
                       [0, 0, 0, 0, 1],
                       [1, 1, 0, 0, 0],
                       [1, 1, 0, 0, 0]], bool)
    assert constant_features.stage_before_fall(stage, fallen) == [1, 1, 1, 0, 1]
    assert constant_features.stage_before_fall(stage, np.zeros_like(fallen)) == [0, 0, 0, 0, 0]
