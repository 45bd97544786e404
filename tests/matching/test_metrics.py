import numpy as np
import pytest

from sgm_odometry.matching.metrics import match_precision_recall
from sgm_odometry.types import Matches


def _m(pairs: list[list[int]]) -> Matches:
    p = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    return Matches(p, np.ones(len(p)), np.zeros(0, np.int64), np.zeros(0, np.int64))


def test_precision_recall_f1() -> None:
    r = match_precision_recall(_m([[0, 1], [2, 3], [4, 0]]), _m([[0, 1], [2, 3], [5, 5], [6, 2]]))
    assert r["n_correct"] == 2 and r["precision"] == pytest.approx(2 / 3) and r["recall"] == pytest.approx(0.5)
    assert r["f1"] == pytest.approx(2 * (2 / 3) * 0.5 / (2 / 3 + 0.5))
    assert match_precision_recall(_m([]), _m([[0, 0]]))["recall"] == 0.0
    assert match_precision_recall(_m([[1, 0]]), _m([[0, 1]]))["n_correct"] == 0  # order matters
