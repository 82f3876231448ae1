"""The evaluation protocol: all identities ranked, per-identity intervals, paired differences, records."""

from __future__ import annotations

import json

import numpy as np
import pytest

from testbed.cli import main
from testbed.data.tracks import Tracks
from testbed.data.windows import extract_windows
from testbed.experiments.eval_prediction import protocol_split
from testbed.experiments.stats import bootstrap_ci, identity_means, paired_difference, sha256_file, summarise_errors
from test_eval_prediction import write_scene


def test_split_ranks_every_identity_not_only_those_with_a_window():
    steps = 60
    pos, mask = np.zeros((steps, 10, 2)), np.zeros((steps, 10), bool)
    for p in range(10):  # identity p appears at step 3p; odd ones for 5 steps only (no full window)
        length = 5 if p % 2 else 30
        mask[3 * p: 3 * p + length, p] = True
        pos[:, p, 0] = np.arange(steps) * 0.4
        pos[:, p, 1] = p
    tracks = Tracks(pos, mask, np.arange(10) + 100)
    windows = extract_windows(tracks)
    pool, queries = protocol_split(tracks, windows, 0.8)
    # 8 earliest of all 10 identities pool: 100..107; queries only from 108 (109 owns no window)
    assert set(np.unique(pool.primary_id)) == {100, 102, 104, 106}
    assert set(np.unique(queries.primary_id)) == {108}


def test_identity_means_and_bootstrap_against_brute_force():
    values = np.array([1.0, 3.0, 2.0, 10.0])
    ids = np.array([7, 7, 9, 4])
    uniq, means = identity_means(values, ids)
    assert uniq.tolist() == [4, 7, 9] and means.tolist() == [10.0, 2.0, 2.0]
    s = summarise_errors(values, ids)
    assert s["per_window"] == 4.0 and s["per_identity"] == pytest.approx(14 / 3)
    lo, hi = s["ci95"]
    assert 2.0 <= lo <= 14 / 3 <= hi <= 10.0
    assert bootstrap_ci(means) == bootstrap_ci(means)  # seeded


def test_paired_difference_says_tie_or_who_is_lower():
    rng = np.random.default_rng(0)
    ids = np.repeat(np.arange(40), 3)
    a = rng.uniform(0.5, 1.5, len(ids))
    assert paired_difference(a, a + rng.normal(0, 0.01, len(ids)), ids)["verdict"] == "tie"
    d = paired_difference(a, a + 0.2, ids)
    assert d["verdict"] == "A lower" and d["per_identity"] == pytest.approx(-0.2)
    assert d["ci95"][1] < 0 and d["relative"] < 0
    assert paired_difference(a + 0.2, a, ids)["verdict"] == "B lower"
    with pytest.raises(ValueError):
        paired_difference(a, a[:-1], ids)


def test_eval_pred_json_records_protocol_seeds_and_checkpoint(tmp_path, capsys):
    f = tmp_path / "eth_like.txt"
    write_scene(f, n_peds=14, seed=2)
    out = tmp_path / "res.json"
    assert main(["eval-pred", str(f), "--predictors", "cv,cvm_s,trajicl@stes,trajicl@pg_es", "--seeds", "2",
                 "--json", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "per-identity" in text and "trajicl@pg_es | trajicl@stes" in text
    data = json.loads(out.read_text())
    from testbed.predict.trajicl.predictor import DEFAULT_CHECKPOINT
    assert data["checkpoints"] == {str(DEFAULT_CHECKPOINT): sha256_file(DEFAULT_CHECKPOINT)}
    assert "first appearance" in data["protocol"]["split"] and data["command"]
    rows = {r["predictor"]: r for r in data["results"]}
    for r in rows.values():
        assert {"file", "scene", "predictor", "min_ade", "min_fde"} <= r.keys()
    assert rows["cvm_s"]["seeds"] == [0, 1] and rows["cv"]["seeds"] == [0]
    s = rows["cvm_s"]["summary"]["min_fde"]
    assert s["per_window"] == pytest.approx(rows["cvm_s"]["min_fde"]) and s["ci95"][0] <= s["per_identity"] <= s["ci95"][1]
    pairs = {(d["a"], d["b"]) for d in data["paired"]}
    assert ("trajicl@pg_es", "trajicl@stes") in pairs


def test_markdown_table_lines_and_alignment():
    from testbed.experiments.report import markdown_table

    assert markdown_table(["a", "b"], [[1, "x"], [2.5, ""]], align=".r") == [
        "| a | b |", "|---|---:|", "| 1 | x |", "| 2.5 |  |"]
    with pytest.raises(ValueError, match="row 0 has 1 cells"):
        markdown_table(["a", "b"], [["only one"]])
