"""Paired v7 - v7c (control) per identity, from two compare_checkpoints runs on the same layouts.

    python docs/results/v7_agent_frame/pair_v7_control.py RUN_V6_V7/compare.json RUN_V6_V7C/compare.json

(the runs' full compare.json, with their per-query rows; here /work/runs/cmp_v7_val and cmp_v7c_val)."""
import json
import sys

from testbed.experiments.stats import paired_difference

a = json.load(open(sys.argv[1]))["per_query"]
b = json.load(open(sys.argv[2]))["per_query"]
assert sorted(a) == sorted(b), "layouts differ"
for i, lay in enumerate(sorted(a)):  # same queries: v6 identical in both runs
    assert a[lay]["v6:stes"]["fde"] == b[lay]["v6:stes"]["fde"], lay
for m in ("zero_shot", "stes", "pg_es_min"):
    fa, fb, ids = [], [], []
    for i, lay in enumerate(sorted(a)):
        qa, qb = a[lay][f"v7:{m}"], b[lay][f"v7c:{m}"]
        assert qa["ids"] == qb["ids"]
        fa += qa["fde"]; fb += qb["fde"]; ids += [i * 10_000_000 + x for x in qa["ids"]]
    print(m, "v7 - v7c:", paired_difference(fa, fb, ids))
