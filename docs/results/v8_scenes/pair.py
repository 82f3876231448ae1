"""Paired A - B per identity for every method, from one compare_checkpoints run (its full compare.json,
with the per-query rows), for checkpoint pairs the run's own table leaves out.

    python docs/results/v8_scenes/pair.py RUN/compare.json A B   # e.g. v8_640 v8_160
"""
import json
import sys

from testbed.experiments.stats import paired_difference

per_query = json.load(open(sys.argv[1]))["per_query"]
a_name, b_name = sys.argv[2], sys.argv[3]
methods = sorted({key.split(":", 1)[1] for lay in per_query.values() for key in lay})
for m in methods:
    fa, fb, ids = [], [], []
    for i, lay in enumerate(sorted(per_query)):
        qa, qb = per_query[lay][f"{a_name}:{m}"], per_query[lay][f"{b_name}:{m}"]
        assert qa["ids"] == qb["ids"], lay
        fa += qa["fde"]; fb += qb["fde"]; ids += [i * 10_000_000 + x for x in qa["ids"]]
    d = paired_difference(fa, fb, ids)
    lo, hi = d["ci95"]
    print(f"{m}: {a_name} - {b_name}, minFDE per identity {d['per_identity']:+.4f} [{lo:+.4f}, {hi:+.4f}] m "
          f"({100 * d['relative']:+.1f} %, {d['verdict']}), per window {d['per_window']:+.4f}, "
          f"{d['n_identities']} identities")
