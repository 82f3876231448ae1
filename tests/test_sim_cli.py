"""`testbed sim` and `testbed bench sim` end to end on small runs."""

import json

import numpy as np

from testbed.cli import main
from testbed.data.formats import read_eth_ucy, read_npz


def test_sim_cli_writes_tracks_and_summary(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["sim", "bottleneck_door", "--duration", "8", "--seed", "1", "--out", str(out),
                 "--format", "both", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "mean speed [m/s]" in text and "max penetration [cm]" in text
    summary = json.loads((out / "summary.json").read_text())
    tracks = read_npz(out / "tracks.npz")
    assert tracks.num_steps == 21 and tracks.num_tracks == summary["spawned"]
    eth = read_eth_ucy(out / "tracks.txt")
    assert eth.mask.sum() == tracks.mask.sum()
    assert summary["max_penetration_cm"] < 2.0
    assert summary["config"]["substeps"] == 4


def test_sim_cli_bad_scene_is_a_one_line_error(capsys):
    assert main(["sim", "no_such_scene", "--duration", "1", "--no-progress"]) == 2
    assert "no_such_scene" in capsys.readouterr().err


def test_bench_sim_runs_and_writes_json(tmp_path, capsys):
    path = tmp_path / "bench.json"
    assert main(["bench", "sim", "--sizes", "20", "--repeats", "1", "--steps", "2", "--json", str(path),
                 "--no-progress"]) == 0
    record = json.loads(path.read_text())
    by = {r["stepper"]: r for r in record["results"]}
    assert by["full"]["ms_per_step"] > 0 and by["raw"]["ms_per_step"] > 0
    assert by["full"]["cpu_ms_per_step"] > 0 and by["raw"]["cpu_ms_per_step"] > 0
    assert record["machine"]["cpu_count"] >= 1
    assert "| N |" in capsys.readouterr().out
    assert np.isfinite(by["full"]["mean_population"])
