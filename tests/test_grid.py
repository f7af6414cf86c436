"""Moving rows between dense (T, N, ...) grids and their present rows, against numpy's own
2-D indexing."""

import numpy as np

from simgen import grid


def _mask(T=7, N=5, seed=0):
    present = np.random.default_rng(seed).random((T, N)) < 0.6
    flat = np.flatnonzero(present)
    t, i = np.nonzero(present)
    return present, flat, t, i


def test_flat_rows_are_frame_major_like_nonzero():
    present, flat, t, i = _mask()
    np.testing.assert_array_equal(np.divmod(flat, present.shape[1]), (t, i))


def test_gather_matches_2d_indexing_for_any_trailing_shape():
    present, flat, t, i = _mask()
    rng = np.random.default_rng(1)
    for trailing in ((), (2,), (4,), (3, 4)):
        a = rng.normal(size=present.shape + trailing)
        np.testing.assert_array_equal(grid.gather(a, flat), a[t, i])


def test_scatter_fills_the_rest_and_matches_2d_assignment():
    present, flat, t, i = _mask()
    T, N = present.shape
    values = np.arange(len(flat) * 3, dtype=float).reshape(-1, 3)
    got = grid.scatter(flat, (T, N, 3), values)
    want = np.full((T, N, 3), np.nan)
    want[t, i] = values
    np.testing.assert_array_equal(got, want)
    assert np.isnan(got[~present]).all()


def test_scatter_of_flags_and_scalars():
    present, flat, t, i = _mask()
    shape = present.shape
    np.testing.assert_array_equal(grid.scatter(flat, shape, True, fill=False), present)
    flags = np.arange(len(flat)) % 2 == 0
    got = grid.scatter(flat, shape, flags, fill=False)
    assert got.dtype == bool
    want = np.zeros(shape, dtype=bool)
    want[t, i] = flags
    np.testing.assert_array_equal(got, want)
    # A scalar broadcast over the rows of a vector grid.
    got = grid.scatter(flat, shape + (2,), np.array([1.5, -2.0]))
    np.testing.assert_array_equal(got[present], np.tile([1.5, -2.0], (len(flat), 1)))


def test_no_rows():
    out = grid.scatter(np.zeros(0, dtype=np.int64), (3, 0, 2), np.zeros((0, 2)))
    assert out.shape == (3, 0, 2)
    assert grid.gather(np.zeros((3, 0, 2)), np.zeros(0, dtype=np.int64)).shape == (0, 2)


def test_take_frames_matches_take_along_axis():
    rng = np.random.default_rng(2)
    idx = rng.integers(0, 7, size=(7, 5))
    for trailing in ((), (2,)):
        a = rng.normal(size=(7, 5) + trailing)
        want = np.take_along_axis(a, idx.reshape(idx.shape + (1,) * len(trailing)), axis=0)
        np.testing.assert_array_equal(grid.take_frames(a, idx), want)
