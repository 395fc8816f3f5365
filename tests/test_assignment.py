"""The numpy assignment solver (gpu.sh's stand-in for scipy) finds scipy's optimum."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from lasp.shared.training.assignment import assignment_numpy, solve_assignment


@pytest.mark.parametrize("shape", [(1, 1), (3, 7), (7, 3), (20, 20), (60, 300), (300, 40)])
def test_the_numpy_solver_reaches_the_minimal_total_cost(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    for _ in range(5):
        cost = rng.uniform(0, 10, shape)
        cost[rng.uniform(size=shape) < 0.2] = 1e6  # invalid queries, as the matcher masks them
        ref_r, ref_c = linear_sum_assignment(cost)
        rows, cols = assignment_numpy(cost)
        assert len(rows) == min(shape) and len(set(rows)) == len(rows)
        assert len(set(cols)) == len(cols) and np.all(np.diff(rows) > 0)
        assert cost[rows, cols].sum() == pytest.approx(cost[ref_r, ref_c].sum(), rel=1e-9)


def test_ties_and_empty_matrices() -> None:
    rows, cols = assignment_numpy(np.zeros((4, 4)))
    assert list(rows) == [0, 1, 2, 3] and sorted(cols) == [0, 1, 2, 3]
    assert [len(x) for x in assignment_numpy(np.zeros((0, 5)))] == [0, 0]
    with pytest.raises(ValueError, match="2-D"):
        solve_assignment(np.zeros(3))
