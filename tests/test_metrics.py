import numpy as np
import pytest

from testbed.metrics import min_ade, min_ade_fde, min_fde, ranked_ade, ranked_fde


def brute(pred, gt):
    ades, fdes = [], []
    for n in range(pred.shape[0]):
        best_a, best_f = np.inf, np.inf
        for k in range(pred.shape[1]):
            errs = [np.hypot(*(pred[n, k, t] - gt[n, t])) for t in range(gt.shape[1])]
            best_a = min(best_a, sum(errs) / len(errs))
            best_f = min(best_f, errs[-1])
        ades.append(best_a)
        fdes.append(best_f)
    return np.array(ades), np.array(fdes)


def test_against_loops():
    rng = np.random.default_rng(0)
    pred, gt = rng.normal(size=(7, 5, 12, 2)), rng.normal(size=(7, 12, 2))
    a, f = brute(pred, gt)
    np.testing.assert_allclose(min_ade(pred, gt), a)
    np.testing.assert_allclose(min_fde(pred, gt), f)
    ma, mf = min_ade_fde(pred, gt)
    assert ma == pytest.approx(a.mean()) and mf == pytest.approx(f.mean())


def test_extra_batch_dims_and_exact_values():
    gt = np.zeros((2, 3, 4, 2))
    pred = np.zeros((2, 3, 2, 4, 2))
    pred[..., 0, :, 0] = 3.0
    pred[..., 1, :, 1] = np.arange(4)  # errors 0, 1, 2, 3 -> ADE 1.5, FDE 3
    np.testing.assert_allclose(min_ade(pred, gt), 1.5)
    np.testing.assert_allclose(min_fde(pred, gt), 3.0)
    assert min_ade(pred, gt).shape == (2, 3)


def test_ranked():
    gt = np.zeros((1, 3, 2))
    pred = np.stack([np.full((3, 2), v) for v in (1.0, 2.0, 0.5)])[None]
    np.testing.assert_allclose(ranked_ade(pred, gt), np.sqrt(2))
    np.testing.assert_allclose(ranked_fde(pred, gt, order=np.array([[2, 0, 1]])), 0.5 * np.sqrt(2))
    with pytest.raises(ValueError, match="rank"):
        ranked_ade(pred, gt, rank=3)


def test_shape_errors():
    with pytest.raises(ValueError, match="gt has shape"):
        min_ade(np.zeros((2, 20, 12, 2)), np.zeros((2, 11, 2)))
