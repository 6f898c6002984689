"""Unfinished and truncated bags (issue #11, item 1, offline part): every message that
reached the disk before the cut is read back, ``formation_bag_repair`` makes the bag
whole (rosbags and the mcap library open it), ``formation_analyze`` says what it
recovered.  The ground truth of "reached the disk" is the intact file's own MCAP
index (chunk index + message index records), not the recovery parser."""

from __future__ import annotations

import json
import shutil
from collections import Counter
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import ChunkIndex, MessageIndex
from mcap.stream_reader import StreamReader
from run_bags import simulate, write_sim_bag

from formation_control.bag.reader import read_run
from formation_control.bag.recovery import (
    RecoveryError,
    bag_problem,
    recover_bag,
    repair_bag,
    scan_mcap,
)

N_CUTS = 24


@pytest.fixture(scope="module")
def sim():
    return simulate(2.0)


@pytest.fixture(scope="module")
def full_bag(sim, tmp_path_factory):
    sc, res = sim
    bag = tmp_path_factory.mktemp("full") / "bag"
    write_sim_bag(bag, sc, res)
    return bag


def _messages(mcap: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, data) of every message, read by the mcap library (needs a summary)."""
    with mcap.open("rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None
        return [
            (ch.topic, m.log_time, bytes(m.data))
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ]


def _message_ends(mcap: Path) -> list[tuple[int, int, int]]:
    """``(end offset, channel id, log time)`` of each message record, from the file's index."""
    raw = mcap.read_bytes()
    records = list(StreamReader(BytesIO(raw), emit_chunks=True).records)
    ends = []
    for ci in (r for r in records if isinstance(r, ChunkIndex)):
        start = ci.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(ci.compression) + 8
        assert ci.compression == ""
        pos = ci.chunk_start_offset + ci.chunk_length
        while pos < ci.chunk_start_offset + ci.chunk_length + ci.message_index_length:
            rec = next(
                r
                for r in StreamReader(BytesIO(raw[pos:]), skip_magic=True, emit_chunks=True).records
            )
            assert isinstance(rec, MessageIndex)
            for log_time, off in rec.records:
                length = int.from_bytes(raw[start + off + 1 : start + off + 9], "little")
                ends.append((start + off + 9 + length, rec.channel_id, log_time))
            pos += 9 + int.from_bytes(raw[pos + 1 : pos + 9], "little")
    return ends


def test_index_ground_truth_is_complete(full_bag):
    mcap = next(full_bag.glob("*.mcap"))
    assert len(_message_ends(mcap)) == len(_messages(mcap)) > 4000


def test_random_cuts_recover_every_message_before_the_cut(full_bag, tmp_path):
    mcap = next(full_bag.glob("*.mcap"))
    full = _messages(mcap)
    ends = _message_ends(mcap)
    size = mcap.stat().st_size
    rng = np.random.default_rng(11)
    cuts = sorted(
        {int(c) for c in rng.integers(8, size, N_CUTS - 4)} | {9, 200, size - 1, size - 30}
    )
    assert len(cuts) >= 20
    totals = []
    for cut in cuts:
        bag = tmp_path / f"cut{cut}"
        shutil.copytree(full_bag, bag)
        (bag / "metadata.yaml").unlink()
        with (bag / mcap.name).open("r+b") as fh:
            fh.truncate(cut)
        assert bag_problem(bag) is not None
        expected_n = sum(1 for e, _, _ in ends if e <= cut)
        sal = repair_bag(bag)
        assert sal.messages == expected_n, (cut, sal.summary())
        assert bag_problem(bag) is None
        # the repaired file opens in the mcap library: exactly the messages before the cut
        got = _messages(bag / mcap.name)
        assert len(got) == expected_n
        assert not Counter(got) - Counter(full)  # each one a message of the full bag
        # ... and in rosbags, with the counts of metadata.yaml
        run = read_run(bag, required=())
        assert sum(run["counts"].values()) == expected_n
        totals.append(expected_n)
    assert totals == sorted(totals) and totals[-1] == len(full) and totals[0] == 0


def test_cut_messages_are_the_prefix_of_the_full_bag(full_bag, tmp_path):
    """Compare content, topic by topic: the recovered messages are the full bag's first ones."""
    mcap = next(full_bag.glob("*.mcap"))
    full = _messages(mcap)
    bag = tmp_path / "half"
    shutil.copytree(full_bag, bag)
    (bag / "metadata.yaml").unlink()
    with (bag / mcap.name).open("r+b") as fh:
        fh.truncate(mcap.stat().st_size // 2)
    sal = repair_bag(bag)
    got = _messages(bag / mcap.name)
    assert 0 < sal.messages == len(got) < len(full)
    for topic in {t for t, _, _ in full}:
        f = [(t, d) for tp, t, d in full if tp == topic]
        g = [(t, d) for tp, t, d in got if tp == topic]
        assert f[: len(g)] == g, topic


def test_missing_metadata_only(full_bag, tmp_path):
    bag = tmp_path / "nometa"
    shutil.copytree(full_bag, bag)
    (bag / "metadata.yaml").unlink()
    assert bag_problem(bag) == "no metadata.yaml"
    before = read_run(full_bag, required=())
    sal = repair_bag(bag)
    after = read_run(bag, required=())
    assert sal.messages == sum(before["counts"].values())
    assert after["counts"] == before["counts"]
    for name, r in before["robot"].items():
        for key, v in r.items():
            np.testing.assert_array_equal(after["robot"][name][key], v)


def test_unclosed_writer(sim, tmp_path):
    """A recorder that never closes (SIGKILL): the file is a prefix of the closed one."""
    sc, res = sim
    write_sim_bag(tmp_path / "closed", sc, res)
    rec = write_sim_bag(tmp_path / "open", sc, res, close=False)
    try:
        mcap_open = tmp_path / "open" / "open.mcap"
        rec._writer.storage.bio.flush()
        raw_open = mcap_open.read_bytes()
        raw_closed = (tmp_path / "closed" / "closed.mcap").read_bytes()
        assert raw_closed.startswith(raw_open) and len(raw_open) < len(raw_closed)
        ends = _message_ends(tmp_path / "closed" / "closed.mcap")
        expected = sum(1 for e, _, _ in ends if e <= len(raw_open))
        copy = tmp_path / "killed"
        shutil.copytree(tmp_path / "open", copy)
        assert "no MCAP footer" in bag_problem(copy)
        sal = repair_bag(copy)
        assert sal.messages == expected > 0
        assert len(_messages(copy / "open.mcap")) == expected
    finally:
        rec.close()


def test_finished_bag_is_left_alone(full_bag):
    before = {p.name: p.stat().st_mtime_ns for p in full_bag.iterdir()}
    sal = repair_bag(full_bag)
    assert sal.complete and sal.messages > 0
    assert {p.name: p.stat().st_mtime_ns for p in full_bag.iterdir()} == before


def test_not_an_mcap(tmp_path):
    bag = tmp_path / "junk"
    bag.mkdir()
    (bag / "junk.mcap").write_bytes(b"not an mcap at all")
    with pytest.raises(RecoveryError, match="not an MCAP file"):
        scan_mcap(bag / "junk.mcap")
    with pytest.raises(RecoveryError, match="exists already"):
        recover_bag(bag, bag)


# --------------------------------------------------------------------------- the commands
def test_formation_bag_repair_cli(full_bag, tmp_path, capsys):
    from formation_control.tools.bag_repair import main

    bag = tmp_path / "b"
    shutil.copytree(full_bag, bag)
    (bag / "metadata.yaml").unlink()
    mcap = next(bag.glob("*.mcap"))
    with mcap.open("r+b") as fh:
        fh.truncate(mcap.stat().st_size * 2 // 3)
    assert main([str(bag), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "would recover" in out and not (bag / "metadata.yaml").exists()
    assert main([str(bag)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "repaired" in out[0] and "messages" in out[0], out
    assert main([str(bag)]) == 0
    assert "nothing to do" in capsys.readouterr().out
    assert main([str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0]


def test_formation_analyze_reads_unfinished_bag(full_bag, tmp_path, capsys):
    from formation_control.tools.analyze import main

    assert main([str(full_bag), "--out", str(tmp_path / "ref")]) == 0
    bag = tmp_path / "cut"
    shutil.copytree(full_bag, bag)
    (bag / "metadata.yaml").unlink()
    mcap = next(bag.glob("*.mcap"))
    with mcap.open("r+b") as fh:
        fh.truncate(mcap.stat().st_size * 3 // 4)
    capsys.readouterr()
    assert main([str(bag), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "is unfinished (no metadata.yaml" in out and "recovered" in out, out
    assert "formation_bag_repair" in out
    assert "ended before its planned duration" in out
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["bag_recovery"]["messages"] > 0 and not m["coverage"]["complete"]
    assert m["coverage"]["ended_early"] and m["duration"] < m["coverage"]["planned_duration"]
    # the bag itself is not modified, no temporary copy is left behind
    assert not (bag / "metadata.yaml").exists()
    assert sorted(p.name for p in (tmp_path / "out").iterdir() if p.name.startswith(".")) == []
    # the recovered samples are the full run's samples
    ref = np.loadtxt(tmp_path / "ref" / "timeseries.csv", delimiter=",", skiprows=1)
    got = np.loadtxt(tmp_path / "out" / "timeseries.csv", delimiter=",", skiprows=1)
    assert 0 < len(got) < len(ref)
    np.testing.assert_array_equal(got, ref[: len(got)])
