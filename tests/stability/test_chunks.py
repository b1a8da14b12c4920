"""How a sweep's samples are split into chunks (``basins.chunk_bounds``): each sample once, at most
``batch`` per chunk, sizes within one of each other, a chunk for every worker when there are
samples enough, no more chunks than balancing needs, and the same starts whatever the split."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from drake_ibvs.scenarios import load_scenario
from drake_ibvs.stability.basins import chunk_bounds, sweep_chunks
from drake_ibvs.stability.sweep_spec import SweepSpec


@given(samples=st.integers(0, 10**5), batch=st.integers(1, 10**4), workers=st.integers(1, 64))
def test_chunks_cover_the_samples_at_most_a_batch_each_balanced_over_the_workers(
    samples, batch, workers
):
    bounds = chunk_bounds(samples, batch, workers)
    sizes = [stop - start for start, stop in bounds]
    assert [start for start, _ in bounds[1:]] == [stop for _, stop in bounds[:-1]]
    assert sum(sizes) == samples and (not bounds or bounds[0][0] == 0)
    if samples == 0:
        return
    assert min(sizes) >= 1 and max(sizes) <= batch and max(sizes) - min(sizes) <= 1
    assert len(bounds) >= min(workers, samples)  # no worker idles while a sample waits
    fewest = -(-samples // batch)  # chunks of ``batch`` samples
    balanced = -(-fewest // workers) * workers
    assert len(bounds) == min(balanced, samples)  # no more than balancing needs


def test_ten_thousand_starts_on_two_workers():
    assert [b - a for a, b in chunk_bounds(10_000, 5_000, 2)] == [5_000, 5_000]
    # Batches of 2000: 6 chunks, not 5 (one worker alone on the fifth).
    assert len(chunk_bounds(10_000, 2_000, 2)) == 6
    assert [b - a for a, b in chunk_bounds(4, 2, 3)] == [1, 1, 2]


def test_every_sample_starts_where_it_would_whatever_the_split():
    base = load_scenario("paper-case2")
    spec = SweepSpec(slice="random", samples=37, jacobians=("stereo",), sensors=(False,))
    reference = None
    for batch, workers in [(37, 1), (10, 1), (10, 3), (5, 2), (1, 4)]:
        chunks = sweep_chunks(base, spec, batch=batch, workers=workers)
        indices = np.concatenate([chunk[1] for chunk in chunks])
        assert np.array_equal(indices, np.arange(37))
        assert max(len(chunk[1]) for chunk in chunks) <= batch
        errors = np.concatenate([chunk[3] for chunk in chunks])
        if reference is None:
            reference = errors
        assert np.array_equal(errors, reference)
