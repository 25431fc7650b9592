"""The recorder's core writer, on real files and in-memory streams, without Zenoh."""
import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding

from shared import messages as m
from shared.keys import Keys
from shared.recording import reader
from shared.recording.writer import McapRecorder
from tests.recording.publisher import example_items

K = Keys("testbot")


class FakeClock:
    def __init__(self):
        self.ns = 0

    def __call__(self):
        return self.ns


def memory_recorder(**kw):
    streams = []

    def open_part(i):
        streams.append(io.BytesIO())
        return streams[-1]

    return McapRecorder(open_part, metadata={"robot_id": "testbot"}, **kw), streams


def file_recorder(tmp_path, **kw):
    paths = []

    def open_part(i):
        paths.append(tmp_path / f"rec_{i:03d}.mcap")
        return open(paths[-1], "wb")

    rec = McapRecorder(open_part, metadata={"robot_id": "testbot", "git_revision": "abc"},
                       close_part=lambda s: s.close(), **kw)
    return rec, paths


def read_all(stream: io.BytesIO):
    stream.seek(0)
    return list(make_reader(stream).iter_messages(log_time_order=False))


def test_every_payload_is_recorded_byte_exact_on_a_channel_per_key_with_msgpack_encoding():
    rec, streams = memory_recorder()
    items = example_items("testbot")
    for i, (key, payload) in enumerate(items):
        rec.write(key, payload, log_time_ns=1000 + i)
    rec.finish()
    got = read_all(streams[0])
    assert [(c.topic, bytes(msg.data)) for _, c, msg in got] == items
    assert {c.message_encoding for _, c, _ in got} == {MessageEncoding.MessagePack}
    assert len({c.id for _, c, _ in got}) == len({k for k, _ in items})
    by_topic = {c.topic: s for s, c, _ in got}
    assert by_topic[K.blendshapes].name == "morpheus.blendshapes.v1"
    assert by_topic[K.blendshapes].encoding == ""  # self-describing msgpack, see writer.py


def test_publish_time_is_the_payload_stamp_else_the_zenoh_time_else_the_log_time():
    rec, streams = memory_recorder()
    good = m.Estop(True, stamp_ns=123_456)
    rec.write(K.estop, good.encode(), log_time_ns=10, zenoh_time_ns=99)
    rec.write(K.estop, b"\xc1garbage", log_time_ns=11, zenoh_time_ns=77)
    rec.write(K.estop, b"\xc1garbage", log_time_ns=12, zenoh_time_ns=None)
    rec.finish()
    got = [(msg.log_time, msg.publish_time) for _, _, msg in read_all(streams[0])]
    assert got == [(10, 123_456), (11, 77), (12, 12)]


def test_sequence_numbers_count_per_channel_from_one():
    rec, streams = memory_recorder()
    for i in range(6):
        key = K.estop if i % 3 else K.face
        rec.write(key, b"x", log_time_ns=i)
    rec.finish()
    seqs = {}
    for _, c, msg in read_all(streams[0]):
        seqs.setdefault(c.topic, []).append(msg.sequence)
    assert seqs == {K.face: [1, 2], K.estop: [1, 2, 3, 4]}


def test_payloads_that_fail_their_schema_are_kept_and_counted():
    rec, streams = memory_recorder()
    frame = m.BlendshapeFrame("u", 0, np.zeros(33, np.float32)).encode()
    assert rec.write(K.blendshapes, frame, 1) is True
    assert rec.write(K.blendshapes, b"\x81\xa1v\x01", 2) is False
    assert rec.write(K.motors, frame, 3) is False  # a valid message on the wrong key
    assert rec.write("morpheus/testbot/test/other", b"?", 4) is False
    rec.finish()
    assert rec.stats.invalid == 2 and rec.stats.unknown_key == 1
    assert rec.stats.invalid_by_key == {K.blendshapes: 1, K.motors: 1}
    got = read_all(streams[0])
    assert [bytes(msg.data) for _, _, msg in got] == [frame, b"\x81\xa1v\x01", frame, b"?"]
    assert got[-1][0] is None  # a key with no schema has schema id 0


def test_an_old_chunk_is_flushed_on_tick_and_survives_a_crash(tmp_path):
    clock = FakeClock()
    rec, paths = file_recorder(tmp_path, flush_interval_s=0.5, clock_ns=clock)
    rec.write(K.estop, m.Estop(True).encode(), 1)
    clock.ns = int(0.4e9)
    rec.tick()
    assert reader.recover(paths[0]).messages == []  # still in the open chunk
    clock.ns = int(0.5e9)
    rec.tick()
    # No finish(): what a SIGKILL leaves. The stream reader finds the flushed chunk.
    recovered = reader.recover(paths[0])
    assert [x.log_time for x in recovered.messages] == [1]
    assert not reader.is_finished(paths[0]) and recovered.chunks == 1


def test_a_full_chunk_is_flushed_at_once(tmp_path):
    rec, paths = file_recorder(tmp_path, chunk_bytes=4096, flush_interval_s=60)
    for i in range(3):
        rec.write(K.camera_frame, bytes(3000), i)
    assert rec.stats.chunks_flushed == 1
    assert len(reader.recover(paths[0]).messages) == 2


def test_split_by_size_writes_numbered_complete_files_that_hold_everything(tmp_path):
    rec, paths = file_recorder(tmp_path, chunk_bytes=8 * 1024, split_bytes=32 * 1024)
    rng = np.random.default_rng(1)  # incompressible, so that file sizes follow payload sizes
    payloads = [m.CameraFrame(i, 4, 250, "gray8", rng.bytes(1000)).encode() for i in range(200)]
    for i, p in enumerate(payloads):
        rec.write(K.camera_frame, p, 1000 + i)
    rec.finish()
    assert [p.name for p in paths[:3]] == ["rec_000.mcap", "rec_001.mcap", "rec_002.mcap"]
    assert len(paths) >= 4
    for p in paths:
        assert reader.is_finished(p)
        assert p.stat().st_size < 32 * 1024 + 10 * 1024  # one chunk over at most
        assert reader.metadata(p)["morpheus"]["part"] == str(int(p.stem[-3:]))
    assert [x.data for x in reader.open_messages(paths)] == payloads


def test_split_by_duration_starts_a_new_file_every_n_seconds(tmp_path):
    rec, paths = file_recorder(tmp_path, split_seconds=1.0)
    for i in range(25):  # 2.4 s of log time at 10 Hz
        rec.write(K.estop, m.Estop(False).encode(), int(i * 0.1e9))
    rec.finish()
    counts = [reader.info(p)["messages"] for p in paths]
    assert counts == [10, 10, 5]


def test_every_file_carries_the_metadata_record(tmp_path):
    rec, paths = file_recorder(tmp_path)
    rec.write(K.estop, b"x", 1)
    rec.finish()
    md = reader.metadata(paths[0])["morpheus"]
    assert md == {"robot_id": "testbot", "git_revision": "abc", "part": "0"}


def test_writing_after_finish_is_refused():
    rec, _ = memory_recorder()
    rec.finish()
    rec.finish()  # idempotent
    with pytest.raises(RuntimeError, match="finished"):
        rec.write(K.estop, b"x", 1)


def test_sequence_numbers_run_on_across_split_parts(tmp_path):
    rec, paths = file_recorder(tmp_path, split_seconds=1.0)
    for i in range(15):
        rec.write(K.estop, m.Estop(False).encode(), int(i * 0.1e9))
    rec.finish()
    assert len(paths) == 2
    assert [x.sequence for x in reader.open_messages(paths)] == list(range(1, 16))
