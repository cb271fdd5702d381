import numpy as np
import pytest
import torch

from ekm_lite.data import TrajectorySet
from ekm_lite.data import _atomic_write as atomic_write
from ekm_lite.data import _make_windows as make_windows
from ekm_lite.data import _window_index as window_index
from ekm_lite.data import _window_starts as window_starts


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


def test_window_index_slices_numpy_and_torch_alike():
    obs, ctl = window_index(np.array([0, 7]), history=2, horizon=3)
    assert obs.tolist() == [list(range(0, 6)), list(range(7, 13))]  # y_s .. y_{s+T+n}
    assert ctl.tolist() == [list(range(0, 5)), list(range(7, 12))]  # u_s .. u_{s+T+n-1}
    t_obs, t_ctl = window_index(torch.tensor([0, 7]), history=2, horizon=3)
    assert isinstance(t_obs, torch.Tensor) and t_obs.tolist() == obs.tolist()
    assert t_ctl.tolist() == ctl.tolist()
    obs, ctl = window_index(np.array([4]), history=3)  # the history alone
    assert obs.tolist() == [[4, 5, 6, 7]] and ctl.tolist() == [[4, 5, 6]]
    obs, ctl = window_index(np.array([4]), history=0, horizon=2)
    assert obs.tolist() == [[4, 5, 6]] and ctl.tolist() == [[4, 5]]


def test_training_windows_follow_the_convention():
    from ekm_lite.train import WindowSampler

    data = counting_set(chains=3, steps=30)
    T, n = 2, 4
    sampler = WindowSampler(data, history=T, max_rollout=6, device="cpu",
                            generator=torch.Generator().manual_seed(0))
    y_hist, u_hist, u_future, head, y_future = (a.numpy() for a in sampler.sample(64, n))
    chain, s = np.divmod(y_hist[:, 0, 0], 1000)  # y holds 1000 * chain + its time index
    assert set(chain) == {0, 1, 2} and 0 <= s.min() and s.max() <= 30 - T - 6
    at = lambda k: s[:, None] + np.arange(k)  # noqa: E731
    np.testing.assert_array_equal(y_hist[..., 0], 1000 * chain[:, None] + at(T + 1))
    np.testing.assert_array_equal(u_hist[..., 0], at(T))
    np.testing.assert_array_equal(u_future[..., 0], T + at(n))
    np.testing.assert_array_equal(y_future[..., 0], 1000 * chain[:, None] + T + 1 + at(n))
    # the head at T..T+n: the lifted state's own step, then every predicted one
    np.testing.assert_array_equal(head[..., 0], 1000 * chain[:, None] + T + at(n + 1) + 0.5)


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
    from ekm_lite.data import _cache_dir as cache_dir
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
