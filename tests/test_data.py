import numpy as np
import pytest

from ekm_lite.data import TrajectorySet, atomic_write, make_windows, window_starts


def counting_set(chains=2, steps=30, n_y=3, n_u=2):
    """y, u and head hold their own time index, so windows can be checked by value."""
    t = np.arange(steps + 1, dtype=float)
    y = np.broadcast_to(t[None, :, None], (chains, steps + 1, n_y)).copy()
    u = np.broadcast_to(t[None, :-1, None], (chains, steps, n_u)).copy()
    y += 1000 * np.arange(chains)[:, None, None]
    head = y[..., :1] + 0.5
    return TrajectorySet(y=y, u=u, head=head, head_names=("h",))


def test_windows_follow_the_convention():
    data = counting_set()
    T, n = 2, 5
    w = make_windows(data, history=T, horizon=n)
    assert w.y_hist.shape == (6, T + 1, 3) and w.u_hist.shape == (6, T, 2)
    assert w.u_future.shape == (6, n, 2) and w.head.shape == (6, n, 1)
    s = 0  # the first window: y_0..y_T, u_0..u_{T-1}, u_T..u_{T+n-1}, head at T+1..T+n
    np.testing.assert_array_equal(w.y_hist[0, :, 0], np.arange(s, s + T + 1))
    np.testing.assert_array_equal(w.u_hist[0, :, 0], np.arange(s, s + T))
    np.testing.assert_array_equal(w.u_future[0, :, 0], np.arange(s + T, s + T + n))
    np.testing.assert_array_equal(w.head[0, :, 0], np.arange(s + T + 1, s + T + n + 1) + 0.5)
    # the second chain's windows come after the first chain's
    assert w.y_hist[3, 0, 0] == 1000 and w.y_hist[1, 0, 0] == 8  # starts 0, 8, 16 per chain


def test_default_windows_share_no_observation():
    starts = window_starts(100, history=2, horizon=10)
    spans = [set(range(s, s + 13)) for s in starts]
    assert all(not (a & b) for i, a in enumerate(spans) for b in spans[i + 1:])
    assert starts[-1] + 12 <= 100


def test_windows_errors():
    with pytest.raises(ValueError, match="too short"):
        make_windows(counting_set(steps=5), history=2, horizon=10)
    with pytest.raises(ValueError, match="horizon >= 1"):
        window_starts(10, 2, 0)
    with pytest.raises(ValueError, match="inconsistent shapes"):
        TrajectorySet(y=np.zeros((1, 5, 1)), u=np.zeros((1, 5, 1)), head=np.zeros((1, 5, 1)),
                      head_names=("h",))


def test_atomic_write_leaves_nothing_half_written(tmp_path):
    target = tmp_path / "x.bin"

    def fail(tmp):
        tmp.write_bytes(b"partial")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        atomic_write(target, fail)
    assert not target.exists() and list(tmp_path.iterdir()) == []
    atomic_write(target, lambda tmp: tmp.write_bytes(b"done"))
    assert target.read_bytes() == b"done" and list(tmp_path.iterdir()) == [target]


def test_a_truncated_cache_file_is_reported_with_its_path_and_regenerated(tmp_path, monkeypatch):
    from ekm_lite.data import cache_dir
    from ekm_lite.systems import DoubleWell

    monkeypatch.setenv("EKM_LITE_CACHE", str(tmp_path))
    make = lambda: DoubleWell().dataset(n_steps=400, n_chains=2, seed=5, progress=False)  # noqa
    first = make()
    (path,) = cache_dir().glob("*.npz")
    path.write_bytes(path.read_bytes()[:100])  # truncated, as by a full disk or a killed copy
    with pytest.warns(RuntimeWarning, match=f"cache file {path}.*generated again"):
        again = make()
    np.testing.assert_array_equal(again.y, first.y)
    assert make().y.shape == first.y.shape  # the regenerated file reads back silently
