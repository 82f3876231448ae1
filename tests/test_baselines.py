import numpy as np
import pytest

from testbed.data.windows import WindowSet
from testbed.predict import CVMS, ConstantVelocity, KnnSTES, RetrievalMix, Oracle, Predictor, make_predictor
from testbed.predict.baselines import fill_past, last_state
from testbed.errors import UserError


def straight(n=3, v=(0.5, 0.0)):
    return np.arange(9)[None, :, None] * np.array(v) + np.arange(n)[:, None, None] * np.array([0, 3.0])


def test_cv_extrapolates_and_honours_masks():
    past = straight()
    mask = np.ones((3, 9), bool)
    mask[1, :8] = False  # one observed step -> zero velocity
    mask[2] = False  # none observed -> zeros
    out = ConstantVelocity().predict(past, mask)
    assert out.shape == (3, 1, 12, 2)
    np.testing.assert_allclose(out[0, 0, :, 0], 4.0 + 0.5 * np.arange(1, 13))
    np.testing.assert_allclose(out[1, 0], np.broadcast_to(past[1, 8], (12, 2)))
    np.testing.assert_array_equal(out[2], 0.0)


def test_last_state_with_gap_and_n_vel():
    past = np.zeros((1, 9, 2))
    past[0, :, 0] = np.arange(9) * 1.0
    past[0, 6:, 0] += np.array([0, 1, 2])  # accelerates over the last steps
    mask = np.ones((1, 9), bool)
    mask[0, 8] = False
    pos, vel, obs = last_state(past, mask, n_vel=1)
    np.testing.assert_allclose(vel[0], [2.0, 0])
    np.testing.assert_allclose(pos[0], [8.0 + 2.0, 0])  # x_7 = 8, extrapolated to step 8
    _, vel3, _ = last_state(past, mask, n_vel=3)
    np.testing.assert_allclose(vel3[0], [(8.0 - 4.0) / 3, 0])


def test_cvms_seeded_and_speed_preserved():
    past, mask = straight(), np.ones((3, 9), bool)
    a, b = CVMS(seed=3).predict(past, mask), CVMS(seed=3).predict(past, mask)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (3, 20, 12, 2)
    step = np.linalg.norm(np.diff(a, axis=2), axis=-1)
    np.testing.assert_allclose(step, 0.5)
    assert np.std(a[:, :, -1, 1]) > 0.1  # headings differ


def test_oracle():
    fut = np.ones((2, 12, 2))
    o = Oracle()
    with pytest.raises(RuntimeError):
        o.predict(np.zeros((2, 9, 2)), np.ones((2, 9), bool))
    o.set_future(fut)
    assert o.predict(np.zeros((2, 9, 2)), np.ones((2, 9), bool)).shape == (2, 20, 12, 2)
    o2 = Oracle(lambda p, m: p[:, -1:, :] + np.zeros((len(p), 12, 2)), k=3)
    np.testing.assert_array_equal(o2.predict(straight(), np.ones((3, 9), bool))[:, 2, 0], straight()[:, -1])


def pool_windows(n=30):
    rng = np.random.default_rng(0)
    T = 21
    start = rng.uniform(0, 10, (n, 2))
    traj = start[:, None] + np.arange(T)[None, :, None] * np.array([0.4, 0.1])
    traj[:, 9:, 1] += np.linspace(0, 2, 12)  # futures turn left: unlike constant velocity
    traj = traj[:, None].astype(np.float32)
    return WindowSet(traj, np.ones((n, 1, T), bool), np.arange(n), np.zeros(n, np.int64),
                     np.zeros(n, np.int64), ["s"], 9)


def test_knn_uses_example_displacements():
    w = pool_windows()
    knn = KnnSTES(k=5)
    knn.observe(w)
    q = w.traj[:1, 0, :9].astype(float)
    out = knn.predict(q, np.ones((1, 9), bool))
    expected = w.traj[0, 0, 9:] - w.traj[0, 0, 8] + q[0, -1]
    np.testing.assert_allclose(out[0, 0], expected, atol=1e-5)  # itself ranks first
    for m in range(5):  # every example turns left by 2 m relative to the CV line
        assert out[0, m, -1, 1] - q[0, -1, 1] > 1.5


def test_knn_small_pool_falls_back_to_cvms_and_mix_split():
    w = pool_windows(3)
    knn = KnnSTES(k=20, seed=1)
    knn.observe(w)
    q = w.traj[:2, 0, :9].astype(float)
    out = knn.predict(q, np.ones((2, 9), bool))
    cv = CVMS(seed=1).predict(q, np.ones((2, 9), bool))
    np.testing.assert_allclose(out[:, 3:], cv[:, 3:])
    mix = RetrievalMix(seed=1)
    mix.observe(w)
    out = mix.predict(q, np.ones((2, 9), bool))
    assert out.shape == (2, 20, 12, 2)
    knn.reset()
    assert len(knn.pool) == 0
    np.testing.assert_allclose(knn.predict(q, np.ones((2, 9), bool)), CVMS(seed=1).predict(q, np.ones((2, 9), bool)))


def test_fill_past():
    past = straight(1)
    mask = np.ones((1, 9), bool)
    mask[0, [0, 1, 4]] = False
    np.testing.assert_allclose(fill_past(np.where(mask[..., None], past, 0), mask), past)


def test_registry():
    for name in ("cv", "cvm_s", "oracle", "knn_stes", "mix"):
        p = make_predictor(name)
        assert isinstance(p, Predictor) and p.k in (1, 20)
    with pytest.raises(UserError, match="unknown predictor"):
        make_predictor("nope")
