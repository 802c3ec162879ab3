"""LWR on duplicate-heavy data: duplicates are stored once with their multiplicity, and nothing changes.

The references are written here: the domain radius from its definition (``domain_factor`` times the largest
distance of a training input to its nearest other sample), and the predictions of the dense path, which reads
every sample.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

from torchik.models import LWR


def duplicate_heavy(seed=0):
    g = torch.Generator().manual_seed(seed)
    distinct = torch.rand(10, 3, generator=g, dtype=torch.float64)
    counts = torch.tensor([2500, 2500, 2500, 2500, 2500, 2500, 2000, 2000, 999, 1])  # the last one is a singleton
    x = distinct.repeat_interleave(counts, dim=0)
    theta = torch.rand(x.shape[0], 2, generator=g, dtype=torch.float64)
    return distinct, x, theta


def test_domain_radius_and_in_domain_follow_their_definition():
    distinct, x, theta = duplicate_heavy()
    model = LWR(domain_factor=1.5).fit(x, theta)
    d = np.linalg.norm(distinct.numpy()[:, None] - distinct.numpy()[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    # Every duplicated input has a zero spacing; the singleton's is its distance to the nearest other point.
    assert float(model.domain_radius) == 1.5 * d[-1].min()
    queries = torch.rand(50, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    nearest = np.linalg.norm(queries.numpy()[:, None] - distinct.numpy()[None], axis=-1).min(axis=1)
    assert model.in_domain(queries).tolist() == (nearest <= 1.5 * d[-1].min()).tolist()


def test_neighbour_lists_on_duplicates_equal_the_dense_path():
    _, x, theta = duplicate_heavy()
    queries = torch.rand(40, 3, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    for cutoff in (0.0, 1e-4):  # every query keeps at least 4 distinct points: all fits are well posed
        tree = LWR(cutoff=cutoff, bandwidth_factor=1.0, search="tree").fit(x, theta)
        dense = LWR(cutoff=cutoff, bandwidth_factor=1.0, search="dense").fit(x, theta)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            got, expected = tree(queries), dense(queries)
        assert tree._packed.shape[0] == 10 and tree._packed_counts.sum() == x.shape[0]
        torch.testing.assert_close(got, expected, rtol=1e-9, atol=1e-11)


def test_distinct_inputs_are_not_merged():
    g = torch.Generator().manual_seed(5)
    x = torch.rand(300, 2, generator=g, dtype=torch.float64)
    model = LWR(search="tree").fit(x, x.sum(-1, keepdim=True))
    model(x[:3])
    assert model._packed.shape[0] == 300 and model._packed_counts is None
