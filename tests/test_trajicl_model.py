"""TrajICL network: shapes, masks, example handling, loss, collation and augmentation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from testbed.errors import UserError
from testbed.predict.trajicl import TrajICL, collate_windows, count_parameters, preset
from testbed.predict.trajicl.batch import AugmentConfig, drop_least_similar
from testbed.predict.trajicl.config import TrajICLConfig
from testbed.predict.trajicl.model import winner_takes_all_loss
from testbed.predict.trajicl.model import similarity_rank_encoding, slot_ranks
from trajicl_synthetic import random_batch, synthetic_windows


def _model(**overrides) -> TrajICL:
    torch.manual_seed(0)
    return TrajICL(preset("tiny", **overrides)).eval()


def test_parameter_counts_of_presets():
    counts = {name: count_parameters(TrajICL(preset(name))) for name in ("paper", "cpu", "tiny")}
    print(counts)
    assert 3.7e6 < counts["paper"] < 4.5e6  # the release: about 4.2 M
    assert 1e5 < counts["cpu"] < 5e5
    assert counts["tiny"] < counts["cpu"] < counts["paper"]


def test_config_validation_names_the_field():
    with pytest.raises(UserError, match="n_heads"):
        TrajICLConfig(d_model=30, n_heads=4)
    with pytest.raises(UserError, match="unknown TrajICL config field"):
        TrajICLConfig.from_dict({"d_modle": 3})
    with pytest.raises(UserError, match="preset"):
        preset("huge")


def test_output_shape_and_loss_matches_brute_force():
    model = _model()
    batch = random_batch()
    out = model(batch)
    assert out.pred.shape == (3, 20, 12, 2)
    pred, target = out.pred.detach().numpy(), batch.target.numpy()
    ade = np.sqrt(((pred - target[:, None]) ** 2).sum(-1)).mean(-1)  # (B, K)
    assert out.loss.item() == pytest.approx(ade.min(1).mean(), rel=1e-5)
    assert model(dataclasses.replace(batch, target=None)).loss is None


def test_inference_attention_of_short_sequences_equals_sdpa():
    """Inference runs attention over few key tokens as plain products (faster on CPU); the outputs
    are SDPA's up to rounding, for both layouts, with padded agents and examples (masks)."""
    from testbed.predict.trajicl import model as model_module

    for norm_first in (True, False):
        model, batch = _model(norm_first=norm_first), random_batch()
        with torch.inference_mode():
            fast = model(batch).pred
        old = model_module._SHORT_KEYS
        model_module._SHORT_KEYS = 0  # every attention through SDPA
        try:
            with torch.inference_mode():
                fused = model(batch).pred
        finally:
            model_module._SHORT_KEYS = old
        torch.testing.assert_close(fast, fused, rtol=1e-5, atol=1e-5)
        assert not torch.equal(fast, fused) or old == 0  # the plain path did run


def test_wta_gradient_only_reaches_the_best_mode():
    pred = torch.zeros(2, 3, 4, 2, requires_grad=True)
    target = torch.ones(2, 4, 2)
    with torch.no_grad():
        pred[:, 1] = 0.9  # mode 1 is the closest for both samples
    winner_takes_all_loss(pred, target).backward()
    moved = pred.grad.abs().sum(dim=(2, 3))
    assert (moved[:, 1] > 0).all() and (moved[:, [0, 2]] == 0).all()


def test_relaxed_wta_matches_a_brute_force_reference_and_reaches_every_mode():
    g = torch.Generator().manual_seed(0)
    pred = torch.randn(5, 4, 6, 2, generator=g, requires_grad=True)
    target = torch.randn(5, 6, 2, generator=g)
    relax = 0.2
    loss = winner_takes_all_loss(pred, target, relax)
    ref = 0.0
    for b in range(5):  # per sample: (1 - relax) x the best mode's error + relax x the others' mean
        err = [float(torch.linalg.vector_norm(pred[b, k] - target[b], dim=-1).mean()) for k in range(4)]
        best = min(range(4), key=err.__getitem__)
        ref += (1 - relax) * err[best] + relax * sum(e for k, e in enumerate(err) if k != best) / 3
    assert abs(float(loss) - ref / 5) < 1e-5
    loss.backward()
    assert (pred.grad.abs().sum(dim=(2, 3)) > 0).all()
    assert torch.equal(winner_takes_all_loss(pred, target, 0.0), winner_takes_all_loss(pred, target))
    one = pred[:, :1]
    assert torch.equal(winner_takes_all_loss(one, target, relax), winner_takes_all_loss(one, target))


def test_masked_values_do_not_change_the_output():
    model = _model()
    batch = random_batch()
    ref = model(batch).pred
    noisy = dataclasses.replace(
        batch,
        query=torch.where(batch.query_mask[..., None], batch.query, torch.full_like(batch.query, 1e3)),
        ex_traj=torch.where(batch.ex_mask[..., None], batch.ex_traj, torch.full_like(batch.ex_traj, -1e3)))
    assert torch.allclose(model(noisy).pred, ref, atol=1e-5)


def test_fully_masked_agents_and_examples_give_finite_output():
    model = _model()
    batch = random_batch()
    batch.query_mask[:, 1:] = False  # only the target is observed
    batch.query_mask[0, 0, :8] = False  # a target seen only at its last step
    batch.ex_mask[:, :, 1:] = False
    batch.ex_valid[:] = False
    out = model(batch)
    assert torch.isfinite(out.pred).all() and torch.isfinite(out.loss)
    out.loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_invalid_examples_are_the_same_as_no_examples():
    model = _model()
    batch = random_batch()
    batch.ex_valid[1, :] = False
    none = dataclasses.replace(batch, ex_traj=batch.ex_traj[:, :0], ex_mask=batch.ex_mask[:, :0],
                               ex_rel=batch.ex_rel[:, :0], ex_valid=batch.ex_valid[:, :0])
    with_ex, without = model(batch).pred, model(none).pred
    assert torch.allclose(with_ex[1], without[1], atol=1e-5)
    assert not torch.allclose(with_ex[0], without[0], atol=1e-3)  # valid examples do matter


def test_precomputed_example_features_equal_the_full_path():
    model = _model()
    batch = random_batch()
    batch.ex_valid[0, 0] = False
    B, M, N, T, _ = batch.ex_traj.shape
    feat = model.encode_examples(batch.ex_traj.reshape(B * M, N, T, 2), batch.ex_mask.reshape(B * M, N, T))
    cached = dataclasses.replace(batch, ex_traj=None, ex_mask=None, ex_feat=feat.view(B, M, T, -1))
    assert torch.allclose(model(cached).pred, model(batch).pred, atol=1e-5)


def test_read_tokens_of_examples_give_the_same_prediction_as_every_step():
    """A cache may keep only the example tokens the in-context predictor reads
    (``example_read_tokens``): the prediction is the same bits as from all T steps."""
    model = TrajICL(dataclasses.replace(_model().config, example_token_stride=3)).eval()
    batch = random_batch()
    batch.ex_valid[0, 0] = False
    B, M, N, T, _ = batch.ex_traj.shape
    S = len(model.config.example_token_steps)
    with torch.no_grad():
        feat = model.encode_examples(batch.ex_traj.reshape(B * M, N, T, 2), batch.ex_mask.reshape(B * M, N, T))
        read = model.example_read_tokens(feat)
        assert read.shape == (B * M, S, feat.shape[-1]) and S < T
        assert torch.equal(read, feat[:, list(model.config.example_token_steps)])
        q, qm = model.encode_query(batch.query, batch.query_mask)
        every = model.predict_from_features(q, qm, feat.view(B, M, T, -1), batch.ex_rel, batch.ex_valid)
        only = model.predict_from_features(q, qm, read.view(B, M, S, -1), batch.ex_rel, batch.ex_valid)
        assert torch.equal(every, only)
        with pytest.raises(ValueError, match="examples have 5 tokens"):
            model.predict_from_features(q, qm, feat.view(B, M, T, -1)[:, :, :5], batch.ex_rel, batch.ex_valid)


def test_example_token_stride_reads_every_sth_step_counted_from_the_end():
    assert preset("tiny").example_token_steps == tuple(range(21))
    assert preset("tiny", example_token_stride=3).example_token_steps == (2, 5, 8, 11, 14, 17, 20)
    assert preset("tiny", example_token_stride=21).example_token_steps == (20,)
    assert preset("tiny", example_token_stride=50).example_token_steps == (20,)
    with pytest.raises(UserError, match="example_token_stride"):
        preset("tiny", example_token_stride=0)


def test_example_token_stride_equals_masking_the_unread_example_tokens():
    """Reading every s-th example token is the full predictor with the other example tokens masked
    (attention has no positions), so a strided model is the same function on fewer tokens."""
    full = _model()
    strided = TrajICL(dataclasses.replace(full.config, example_token_stride=4)).eval()
    strided.load_state_dict(full.state_dict())
    batch = random_batch()
    batch.ex_valid[0, 1] = False
    B, M, N, T, _ = batch.ex_traj.shape
    query, query_mask = full.encode_query(batch.query, batch.query_mask)
    feat = full.example_features(batch)  # (B, M, T, D)
    ex_mask = batch.ex_valid[:, :, None].expand(B, M, T).clone()
    unread = torch.ones(T, dtype=torch.bool)
    unread[list(strided.config.example_token_steps)] = False
    masked_mask = ex_mask.clone()
    masked_mask[:, :, unread] = False
    with torch.no_grad():
        want = full.icl(query, query_mask, feat, masked_mask)
        got = strided.icl(query, query_mask, feat, ex_mask)
        assert torch.allclose(got, want, atol=1e-5)
        assert not torch.allclose(full.icl(query, query_mask, feat, ex_mask), want, atol=1e-4)
        assert strided(batch).pred.shape == (B, 20, 12, 2)


def test_example_order_only_matters_through_srpe():
    batch = random_batch()
    perm = torch.tensor([2, 0, 3, 1])
    shuffled = dataclasses.replace(batch, ex_traj=batch.ex_traj[:, perm], ex_mask=batch.ex_mask[:, perm],
                                   ex_rel=batch.ex_rel[:, perm], ex_valid=batch.ex_valid[:, perm])
    plain = _model(use_srpe=False)
    assert torch.allclose(plain(batch).pred, plain(shuffled).pred, atol=1e-5)
    ranked = _model()
    assert not torch.allclose(ranked(batch).pred, ranked(shuffled).pred, atol=1e-4)


def test_rcpe_makes_the_output_depend_on_ex_rel():
    batch = random_batch()
    moved = dataclasses.replace(batch, ex_rel=batch.ex_rel + 3.0)
    assert not torch.allclose(_model()(batch).pred, _model()(moved).pred, atol=1e-4)
    assert torch.allclose(_model(use_rcpe=False)(batch).pred, _model(use_rcpe=False)(moved).pred, atol=1e-6)


def test_srpe_ranks_and_values():
    assert slot_ranks(4).tolist() == [3, 2, 1, 0]
    enc = similarity_rank_encoding(torch.tensor([0, 1]), 8)
    assert torch.allclose(enc[0], torch.tensor([0.0, 1.0] * 4))
    assert enc[1, 0] == pytest.approx(np.sin(1.0)) and enc[1, 1] == pytest.approx(np.cos(1.0))


def test_every_parameter_gets_a_gradient():
    model = _model().train()
    model(random_batch()).loss.backward()
    unused = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert unused == []


def test_post_norm_paper_layout_runs():
    model = _model(norm_first=False, dropout=0.1).train()
    out = model(random_batch())
    assert torch.isfinite(out.loss)


def test_batch_validate_names_the_bad_field():
    batch = random_batch()
    batch.validate(21)
    with pytest.raises(UserError, match="ex_rel"):
        dataclasses.replace(batch, ex_rel=batch.ex_rel[:, :2]).validate()
    with pytest.raises(UserError, match="query_mask"):
        dataclasses.replace(batch, query_mask=batch.query_mask.float()).validate()


# -- collation and augmentation ----------------------------------------------------------------


@pytest.fixture(scope="module")
def windows():
    return synthetic_windows(seed=3, n_scenes=2)[1]  # a scene of curving walkers


def test_collate_centres_queries_and_examples(windows):
    rows = np.array([0, 5, 9])
    ex = np.array([[-1, 1, 2], [3, 4, 6], [-1, -1, 7]])
    b = collate_windows(windows.traj, windows.mask, rows, ex)
    assert torch.all(b.query[:, 0, -1] == 0)
    assert torch.all(b.ex_traj[b.ex_valid][:, 0, 8] == 0)
    assert b.ex_valid.tolist() == (ex >= 0).tolist()
    q_origin = windows.traj[rows, 0, 8]
    np.testing.assert_allclose(b.target.numpy(), windows.traj[rows, 0, 9:] - q_origin[:, None], atol=1e-5)
    np.testing.assert_allclose(b.ex_rel[1].numpy(), windows.traj[ex[1], 0, 8] - q_origin[1], atol=1e-5)
    assert not b.ex_mask[0, 0].any() and torch.all(b.ex_traj[0, 0] == 0)


def test_rotation_is_shared_by_a_query_and_its_examples(windows):
    rows = np.array([0, 5, 9])
    ex = np.array([[1, 2], [4, 6], [7, 8]])
    aug = AugmentConfig(rotate=True, noise_std_m=0.0, short_history_prob=0.0, example_drop_prob=0.0)
    plain = collate_windows(windows.traj, windows.mask, rows, ex)
    rot = collate_windows(windows.traj, windows.mask, rows, ex, augment=aug, rng=np.random.default_rng(1))
    # the example's position relative to the target (ex_traj + ex_rel) rotates like the query
    for b in range(3):
        obs = plain.query_mask[b].numpy()
        q_plain = np.concatenate([plain.query[b].numpy()[obs], plain.target[b].numpy()])
        q_rot = np.concatenate([rot.query[b].numpy()[obs], rot.target[b].numpy()])
        R, *_ = np.linalg.lstsq(q_plain, q_rot, rcond=None)  # q_rot = q_plain @ R
        assert np.allclose(R.T @ R, np.eye(2), atol=1e-4) and np.allclose(q_plain @ R, q_rot, atol=1e-4)
        rel_plain = (plain.ex_traj[b, :, 0] + plain.ex_rel[b, :, None]).numpy()
        rel_rot = (rot.ex_traj[b, :, 0] + rot.ex_rel[b, :, None]).numpy()
        np.testing.assert_allclose(rel_plain @ R, rel_rot, atol=1e-4)


def test_short_history_masks_the_front_of_the_target_only(windows):
    rows = np.arange(40)
    aug = AugmentConfig(rotate=False, noise_std_m=0.0, short_history_prob=1.0, min_history=2, example_drop_prob=0.0)
    b = collate_windows(windows.traj, windows.mask, rows, None, augment=aug, rng=np.random.default_rng(0))
    m = b.query_mask[:, 0].numpy()
    assert m[:, -2:].all() and (~m).any()
    assert all((np.diff(row.astype(int)) >= 0).all() for row in m)  # hidden steps are a prefix
    np.testing.assert_array_equal(b.query_mask[:, 1:].numpy(), windows.mask[rows, 1:, :9])


def test_example_dropout_drops_the_least_similar_first():
    valid = np.array([[False, True, True, True], [True, True, True, True]])
    out = drop_least_similar(valid, np.array([2, 1]))
    assert out.tolist() == [[False, False, False, True], [False, True, True, True]]


def test_augmentation_is_deterministic_given_the_rng(windows):
    rows, ex = np.arange(8), np.tile(np.arange(10, 14), (8, 1))
    a = collate_windows(windows.traj, windows.mask, rows, ex, augment=AugmentConfig(), rng=np.random.default_rng(5))
    b = collate_windows(windows.traj, windows.mask, rows, ex, augment=AugmentConfig(), rng=np.random.default_rng(5))
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert (x is None and y is None) or torch.equal(x, y)
    with pytest.raises(UserError, match="rng"):
        collate_windows(windows.traj, windows.mask, rows, ex, augment=AugmentConfig())
