"""How a sweep's samples are split into chunks (``basins.chunk_bounds``): each sample once, the
fewest chunks of at most ``batch``, sizes within one of each other (no small last chunk), the
split independent of the workers, and the same starts whatever the split."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from drake_ibvs.scenarios import load_scenario
from drake_ibvs.stability.basins import chunk_bounds, sweep_chunks
from drake_ibvs.stability.sweep_spec import SweepSpec


@given(samples=st.integers(0, 10**5), batch=st.integers(1, 10**4))
def test_chunks_cover_the_samples_in_the_fewest_equal_chunks_of_at_most_a_batch(samples, batch):
    bounds = chunk_bounds(samples, batch)
    sizes = [stop - start for start, stop in bounds]
    assert [start for start, _ in bounds[1:]] == [stop for _, stop in bounds[:-1]]
    assert sum(sizes) == samples and (not bounds or bounds[0][0] == 0)
    assert len(bounds) == -(-samples // batch)
    if samples:
        assert min(sizes) >= 1 and max(sizes) <= batch and max(sizes) - min(sizes) <= 1


def test_ten_thousand_starts_are_two_chunks_of_five_thousand():
    assert [b - a for a, b in chunk_bounds(10_000, 5_000)] == [5_000, 5_000]
    assert [b - a for a, b in chunk_bounds(10_001, 5_000)] == [3_333, 3_334, 3_334]


def test_every_sample_starts_where_it_would_whatever_the_split():
    base = load_scenario("paper-case2")
    spec = SweepSpec(slice="random", samples=37, jacobians=("stereo",), sensors=(False,))
    reference = None
    for batch in (37, 10, 5, 1):
        chunks = sweep_chunks(base, spec, batch=batch)
        indices = np.concatenate([chunk[1] for chunk in chunks])
        assert np.array_equal(indices, np.arange(37))
        assert max(len(chunk[1]) for chunk in chunks) <= batch
        errors = np.concatenate([chunk[3] for chunk in chunks])
        if reference is None:
            reference = errors
        assert np.array_equal(errors, reference)
