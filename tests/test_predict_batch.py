"""`predict_batch` streams: it reads a pair only when its turn comes, and with
``batch_size`` N runs up to N same-size pairs in one forward pass where the backend takes a batch."""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from helpers import rgb
from litematch_sdk import StereoMatcher

pytestmark = [pytest.mark.filterwarnings("ignore:LiteMatch is running with UNTRAINED"),
              pytest.mark.usefixtures("isolated_home")]


class Recorder:
    """An iterable of pairs that records how many were pulled; shapes[i] sets pair i's size."""

    def __init__(self, shapes: list[tuple[int, int]]):
        self.shapes, self.pulled = shapes, 0

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for i, shape in enumerate(self.shapes):
            self.pulled += 1
            yield rgb(*shape, 2 * i), rgb(*shape, 2 * i + 1)


@pytest.fixture(scope="module")
def torch_matcher(tiny_ckpt: Path) -> StereoMatcher:
    return StereoMatcher(tiny_ckpt, backend="torch")


def test_the_first_result_comes_before_the_rest_is_read(torch_matcher: StereoMatcher) -> None:
    pairs = Recorder([(64, 96)] * 4)
    results = torch_matcher.predict_batch(pairs)
    next(results)
    assert pairs.pulled == 1
    assert len(list(results)) == 3 and pairs.pulled == 4


def test_a_batch_reads_only_its_own_pairs_and_matches_single_runs(torch_matcher: StereoMatcher) -> None:
    shapes = [(64, 96), (64, 96), (64, 96), (61, 93), (96, 96)]
    pairs = Recorder(shapes)
    results = torch_matcher.predict_batch(pairs, batch_size=2)
    first = next(results)
    assert pairs.pulled == 2 and first.metadata["batch"] == 2
    rest = list(results)
    # (64,96) x3 -> a batch of 2, then the third runs with the (61,93) pair (same padded size), then (96,96) alone
    assert [r.metadata["batch"] for r in [first, *rest]] == [2, 2, 2, 2, 1]
    singles = [torch_matcher.predict(l, r) for l, r in Recorder(shapes)]
    for got, want in zip([first, *rest], singles, strict=True):
        assert got.disparity.shape == want.disparity.shape
        np.testing.assert_allclose(got.disparity, want.disparity, rtol=0, atol=1e-4)
        np.testing.assert_allclose(got.confidence, want.confidence, rtol=0, atol=1e-5)
        assert got.metadata["latency_ms"]["model"] > 0


def test_a_graph_of_batch_one_runs_pairs_one_by_one(tiny_graph: Path) -> None:
    m = StereoMatcher(tiny_graph, backend="onnxruntime")
    results = list(m.predict_batch(Recorder([(64, 96)] * 3), batch_size=3))
    assert [r.metadata["batch"] for r in results] == [1, 1, 1]


def test_bad_batch_sizes_are_refused(torch_matcher: StereoMatcher) -> None:
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="batch_size must be an integer >= 1"):
            next(torch_matcher.predict_batch(Recorder([(64, 96)]), batch_size=bad))
