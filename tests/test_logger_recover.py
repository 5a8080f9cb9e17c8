"""``mmpc recover``: a file cut at any byte becomes a valid file holding every complete chunk."""
from __future__ import annotations

import struct

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from mmpc.cli import main as mmpc_main
from mmpc.logger.recover import RecoverError, recover

N_MESSAGES = 400


def _write_reference(path, chunk_size=2000):
    """A finished file with several chunks; returns the message payloads in order."""
    payloads = [struct.pack("<I", i) * (1 + i % 7) for i in range(N_MESSAGES)]
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="test")
        w.add_metadata("mmpc.run", {"seed": "7"})
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid, {"zenoh_key": "mmpc/r/chatter"})
        for i, p in enumerate(payloads):
            w.add_message(cid, log_time=1000 + i, data=p, publish_time=500 + i, sequence=i + 1)
        w.finish()
    return payloads


def _messages(path):
    with open(path, "rb") as f:
        return [(ch.topic, m.data, m.log_time, m.publish_time, m.sequence, dict(ch.metadata))
                for _, ch, m in make_reader(f).iter_messages()]


def _chunk_ends(path):
    """Byte offsets just after each chunk record (and how many messages precede them)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return [(ci.chunk_start_offset + ci.chunk_length, ci) for ci in summary.chunk_indexes]


def test_complete_file_is_copied_whole(tmp_path):
    src, dst = tmp_path / "a.mcap", tmp_path / "b.mcap"
    payloads = _write_reference(src)
    res = recover(src, dst)
    assert res.complete and res.error == ""
    got = _messages(dst)
    assert [g[1] for g in got] == payloads
    assert got[5][2:5] == (1005, 505, 6)  # times and sequence kept
    assert got[0][5] == {"zenoh_key": "mmpc/r/chatter"}
    with open(dst, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["mmpc.run"] == {"seed": "7"}
    assert meta["mmpc.recovered"]["complete"] == "true"


@pytest.mark.parametrize("cut_fraction", [0.15, 0.4, 0.77, 0.99])
def test_cut_file_keeps_every_complete_chunk(tmp_path, cut_fraction):
    src = tmp_path / "full.mcap"
    payloads = _write_reference(src)
    data = src.read_bytes()
    ends = _chunk_ends(src)
    assert len(ends) >= 5, "the reference file must have several chunks"
    summary_start = ends[-1][0]
    cut = int(summary_start * cut_fraction)
    cut_path, out = tmp_path / "cut.mcap", tmp_path / "fixed.mcap"
    cut_path.write_bytes(data[:cut])
    with pytest.raises(Exception):  # the cut file has no footer: a seeking reader refuses it
        with open(cut_path, "rb") as f:
            make_reader(f).get_summary().chunk_indexes  # noqa: B018
    res = recover(cut_path, out)
    assert not res.complete
    # expected: exactly the messages of the chunks that end before the cut (log times are
    # 1000 + index, increasing, so a chunk's messages are those inside its time range)
    complete_chunks = [ci for end, ci in ends if end <= cut]
    n_expected = max((ci.message_end_time - 1000 + 1 for ci in complete_chunks), default=0)
    got = _messages(out)
    assert [g[1] for g in got] == payloads[:n_expected]
    assert res.messages == n_expected
    # what is lost is the chunk the cut falls into and nothing before it
    in_progress = next(ci for end, ci in ends if end > cut)
    assert n_expected == in_progress.message_start_time - 1000


def test_cli_writes_default_output(tmp_path, capsys):
    src = tmp_path / "run.mcap"
    _write_reference(src)
    cut = tmp_path / "run_cut.mcap"
    cut.write_bytes(src.read_bytes()[:3000])
    assert mmpc_main(["recover", str(cut)]) == 0
    out = tmp_path / "run_cut.recovered.mcap"
    assert out.is_file() and "cut after byte" in capsys.readouterr().out
    _messages(out)  # readable


def test_not_mcap_is_a_one_line_error(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello world, not an mcap file")
    with pytest.raises(RecoverError, match="not an MCAP file"):
        recover(bad, tmp_path / "y.mcap")
    assert mmpc_main(["recover", str(bad), "-o", str(tmp_path / "y.mcap")]) == 2
