"""The study's selection rule ``torchik.study.select`` on hand-made ξ matrices [J, R]."""

from __future__ import annotations

import math

import pytest
import torch

from torchik.study import select
from torchik.study.selection import column_stats

inf = math.inf


def test_column_with_lowest_mean_then_its_best_run():
    # Column means 2.0, 1.5, 4.0: j* = 1, although column 0 holds the single smallest entry (run 1).
    xi = torch.tensor([[3.0, 0.5, 2.5],
                       [1.0, 2.0, 1.5],
                       [4.0, 4.0, 4.0]], dtype=torch.float64)
    assert select(xi) == (1, 0)


def test_argmax_would_fail():
    # The worst column (mean 9) and its worst run (10): a flipped argmin gives (2, 1).
    xi = torch.tensor([[2.0, 3.0], [1.0, 5.0], [8.0, 10.0]])
    j, i = select(xi)
    assert (j, i) == (0, 0)
    assert (j, i) != (2, 1)


def test_best_run_is_taken_within_the_selected_column_not_globally():
    xi = torch.tensor([[1.0, 1.0, 1.0], [0.1, 3.0, 3.0]])  # means 1.0 and 2.03
    assert select(xi) == (0, 0)


def test_ties_go_to_the_lowest_index():
    xi = torch.tensor([[2.0, 1.0, 3.0],   # mean 2
                       [1.0, 3.0, 2.0],   # mean 2 (tie with column 0)
                       [5.0, 5.0, 5.0]])
    assert select(xi) == (0, 1)
    assert select(torch.tensor([[4.0, 1.0, 1.0], [9.0, 9.0, 9.0]])) == (0, 1)  # tied runs
    assert select(torch.full((3, 4), 0.25)) == (0, 0)


def test_non_finite_runs_are_left_out_of_the_mean():
    # Column 0: mean over its finite runs 1.0; column 1: 1.5; a failed run (inf) is not the best run.
    xi = torch.tensor([[inf, 1.0, 1.0], [1.5, 1.5, 1.5]])
    assert select(xi) == (0, 1)
    mu, sigma = column_stats(xi)
    assert mu.tolist() == [1.0, 1.5] and sigma.tolist() == [0.0, 0.0]
    # A column whose every run failed is never selected.
    assert select(torch.tensor([[inf, inf], [7.0, 6.0]])) == (1, 1)


def test_column_stats_against_hand_computed_values():
    xi = torch.tensor([[1.0, 2.0, 3.0], [inf, 4.0, 8.0], [inf, inf, 5.0]], dtype=torch.float64)
    mu, sigma = column_stats(xi)
    assert mu[:2].tolist() == [2.0, 6.0] and mu[2] == 5.0
    # Sample standard deviations (n - 1): sqrt(((1-2)² + 0 + (3-2)²) / 2) = 1, sqrt((4 + 4) / 1).
    assert sigma.tolist() == pytest.approx([1.0, math.sqrt(8.0), 0.0])


def test_single_cell():
    assert select(torch.tensor([[0.3]])) == (0, 0)


@pytest.mark.parametrize("xi, exc, needle", [
    (torch.tensor([[inf, inf], [inf, inf]]), ValueError, "no column"),
    (torch.tensor([1.0, 2.0]), ValueError, r"\[J, R\]"),
    (torch.zeros(0, 3), ValueError, "at least one"),
    (torch.zeros(2, 0), ValueError, "at least one"),
    (torch.tensor([[1, 2]]), TypeError, "floating-point"),
    ([[1.0, 2.0]], TypeError, "torch.Tensor"),
])
def test_errors(xi, exc, needle):
    with pytest.raises(exc, match=needle):
        select(xi)
