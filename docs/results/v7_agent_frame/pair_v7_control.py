"""Paired v7 - v7c (control) per identity, from two compare_checkpoints runs on the same layouts."""
import json, sys
sys.path.insert(0, "/work/main/scripts")
import numpy as np
from testbed.experiments.stats import paired_difference
a = json.load(open("/work/runs/cmp_v7_val/compare.json"))["per_query"]
b = json.load(open("/work/runs/cmp_v7c_val/compare.json"))["per_query"]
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
