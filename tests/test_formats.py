"""Round trips and error messages of the track file formats."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from testbed.data import Tracks
from testbed.data.formats import read_eth_ucy, read_npz, read_tracks, write_eth_ucy, write_npz
from testbed.errors import UserError

SHARED = __import__("pathlib").Path(__file__).resolve().parents[2] / "shared" / "data" / "eth_ucy"


def random_tracks(seed=0, T=30, P=7):
    rng = np.random.default_rng(seed)
    mask = np.zeros((T, P), dtype=bool)
    for p in range(P):
        a = rng.integers(0, T - 2)
        b = rng.integers(a + 1, T + 1)
        mask[a:b, p] = True
    pos = rng.normal(size=(T, P, 2)) * 5
    return Tracks(pos, mask, ids=rng.permutation(100)[:P], frame0=40,
                  meta={"flow": np.arange(P, dtype=np.int32), "scene": "x"})


def test_eth_ucy_round_trip(tmp_path):
    tr = random_tracks()
    path = tmp_path / "a.txt"
    write_eth_ucy(tr, path, decimals=6)
    back = read_eth_ucy(path)
    order = np.argsort(tr.ids)
    first = tr.mask.any(axis=1).argmax()  # the reader's grid starts at the first observed frame
    assert back.frame0 == tr.frame0 + 10 * first
    np.testing.assert_array_equal(back.ids, tr.ids[order])
    np.testing.assert_array_equal(back.mask, tr.mask[first:, order][: back.num_steps])
    np.testing.assert_allclose(back.positions, tr.positions[first:, order][: back.num_steps], atol=1e-6)


def test_npz_round_trip_keeps_everything(tmp_path):
    tr = random_tracks(1)
    write_npz(tr, tmp_path / "a.npz")
    back = read_tracks(tmp_path / "a.npz")
    np.testing.assert_array_equal(back.positions, tr.positions)
    np.testing.assert_array_equal(back.mask, tr.mask)
    np.testing.assert_array_equal(back.ids, tr.ids)
    assert back.frame0 == tr.frame0 and back.dt == tr.dt
    np.testing.assert_array_equal(back.meta["flow"], tr.meta["flow"])
    assert back.meta["flow"].dtype == np.int32 and back.meta["scene"] == "x"


@pytest.mark.parametrize("name", ["eth", "hotel", "zara1"])
def test_reads_shared_eth_ucy(name):
    path = SHARED / f"{name}.txt"
    if not path.exists():
        pytest.skip("shared data not present")
    tr = read_eth_ucy(path)
    rows = sum(1 for line in path.read_text().splitlines() if line.strip())
    assert tr.mask.sum() == rows
    counts = {"eth": 360, "hotel": 389, "zara1": 148}
    assert tr.num_tracks == counts[name]


@pytest.mark.parametrize(
    "text, needle",
    [
        ("0\t1\t1.0\n", ":1: expected 4 columns"),
        ("0\t1\t1.0\tabc\n", ":1: not a number"),
        ("0\t1.5\t1.0\t2.0\n", ":1: ped must be an integer"),
        ("0\t1\t1.0\t2.0\n5\t1\t1.0\t2.0\n", "not on the 10-frame grid"),
        ("0\t1\t1.0\t2.0\n0\t1\t1.0\t2.0\n", "appears twice"),
        ("0\t1\tnan\t2.0\n", "non-finite"),
        ("", "no observations"),
    ],
)
def test_eth_ucy_errors_name_file_and_line(tmp_path, text, needle):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(UserError, match=needle) as err:
        read_eth_ucy(path)
    assert "bad.txt" in str(err.value)


def test_npz_rejects_foreign_and_corrupt_files(tmp_path):
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(UserError, match="not a testbed tracks file"):
        read_npz(tmp_path / "other.npz")
    (tmp_path / "corrupt.npz").write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(UserError, match="corrupt.npz"):
        read_npz(tmp_path / "corrupt.npz")


def test_failed_write_keeps_previous_file(tmp_path):
    tr = random_tracks(2)
    path = tmp_path / "a.npz"
    write_npz(tr, path)
    before = path.read_bytes()
    bad = random_tracks(3)
    bad.meta["oops"] = object()
    with pytest.raises(UserError, match="JSON"):
        write_npz(bad, path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["a.npz"]


@settings(max_examples=60, deadline=None)
@given(st.text(alphabet="0123456789.-e \t\nabc#", max_size=200))
def test_eth_ucy_reader_never_crashes(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("fuzz") / "f.txt"
    path.write_text(text)
    try:
        tr = read_eth_ucy(path)
    except UserError:
        return
    assert tr.mask.any()


def test_windows_round_trip_and_rejects_tracks_file(tmp_path):
    from testbed.data.formats import read_windows, write_windows
    from testbed.data.windows import extract_windows

    tr = Tracks(np.cumsum(np.ones((30, 3, 2)) * 0.3, axis=0), np.ones((30, 3), bool), ids=[4, 5, 6])
    ws = extract_windows(tr, scene="line")
    write_windows(ws, tmp_path / "w.npz", meta={"seed": 3})
    back, meta = read_windows(tmp_path / "w.npz")
    assert meta == {"seed": 3} and back.scene_names == ["line"] and back.t_obs == ws.t_obs
    for name in ("traj", "mask", "primary_id", "t0", "scene"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ws, name))
    write_npz(tr, tmp_path / "t.npz")
    with pytest.raises(UserError, match="not a testbed windows file"):
        read_windows(tmp_path / "t.npz")


def test_trajnet_round_trip_and_scenes(tmp_path):
    import json as _json

    from testbed.data.formats import read_trajnet, write_trajnet

    tr = random_tracks(4, T=40, P=5)
    write_trajnet(tr, tmp_path / "a.ndjson", decimals=6)
    back = read_tracks(tmp_path / "a.ndjson")
    order = np.argsort(tr.ids)
    first = tr.mask.any(axis=1).argmax()
    np.testing.assert_array_equal(back.mask, tr.mask[first:, order][: back.num_steps])
    np.testing.assert_allclose(back.positions, tr.positions[first:, order][: back.num_steps], atol=1e-6)
    scenes = [_json.loads(l)["scene"] for l in (tmp_path / "a.ndjson").read_text().splitlines() if '"scene"' in l]
    expected = sum(max(0, run - 20) for run in tr.mask.sum(axis=0))  # each track is one contiguous run
    assert len(scenes) == expected and all(s["e"] - s["s"] == 200 for s in scenes)
    (tmp_path / "bad.ndjson").write_text('{"track": {"f": 0, "p": 1, "x": 1.0}}\n')
    with pytest.raises(UserError, match="bad.ndjson:1: track row needs"):
        read_trajnet(tmp_path / "bad.ndjson")
