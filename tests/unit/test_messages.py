"""Every schema round-trips, and no payload, however broken, raises anything but DecodeError."""
import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared import messages as m
from shared.keys import STREAMS, Keys, schema_for, split_key
from shared.wire import DecodeError, pack_array


def examples() -> list[m.Message]:
    rng = np.random.default_rng(0)
    return [
        m.Utterance("u1", 16000, (rng.standard_normal(1600) * 3000).astype(np.int16),
                    emotion="happy", intensity=0.7, style=2, t0_ns=5, text="look at the sky"),
        m.PcmChunk("s1", 3, 16000, np.zeros(1600, np.int16), final=True),
        m.BlendshapeFrame("u1", 4, rng.random(33).astype(np.float32), t0_ns=9, emotion="sad"),
        m.MotorFrame("u1", 4, np.arange(1, 27, dtype=np.uint16), rng.random(26).astype(np.float32)),
        m.ServoState(7, np.arange(1, 34, dtype=np.uint16), (rng.random(33) * 2000).astype(np.float32),
                     mode="estop"),
        m.Estop(True, cut_pulses=True, source="test", reason="hand in the face"),
        m.CameraFrame(1, 4, 2, "bgr8", bytes(range(24))),
        m.Landmarks(1, True, 480, 480, rng.random((468, 2)).astype(np.float32) * 480,
                    rng.random((468, 3)).astype(np.float32)),
        m.Landmarks(2, False, 480, 480, np.zeros((0, 2), np.float32), np.zeros((0, 3), np.float32)),
        m.FacePosition(True, 0.4, 0.6, 0.3),
    ]


def _equal(a, b):
    for k, v in vars(a).items():
        w = getattr(b, k)
        if isinstance(v, np.ndarray):
            assert v.dtype == w.dtype and v.shape == w.shape and np.array_equal(v, w), k
        else:
            assert v == w, k


@pytest.mark.parametrize("msg", examples(), ids=lambda x: x.KIND)
def test_every_schema_round_trips(msg):
    out = type(msg).decode(msg.encode())
    _equal(msg, out)


def test_every_stream_key_has_a_schema_and_keys_are_under_the_robot():
    k = Keys("morpheus")
    assert set(m.SCHEMAS.values()) == set(STREAMS.values())
    for suffix, schema in STREAMS.items():
        key = k.stream(suffix)
        assert key.startswith("morpheus/morpheus/") and schema_for(key) is schema
    assert split_key(k.alive("inverse")) == ("morpheus", "alive/inverse")
    assert schema_for("other/x") is None


def test_arrays_travel_as_little_endian_raw_bytes():
    wire = msgpack.unpackb(examples()[2].encode())
    assert wire["v"] == 1 and wire["kind"] == "blendshapes"
    assert wire["coeffs"]["dtype"] == "<f4" and wire["coeffs"]["shape"] == [33]
    assert isinstance(wire["coeffs"]["data"], bytes) and len(wire["coeffs"]["data"]) == 132
    big = np.arange(4, dtype=">f4")  # big-endian input is converted, not sent as is
    assert pack_array(big)["dtype"] == "<f4"


def _mutate(msg: m.Message, **changes) -> bytes:
    wire = msgpack.unpackb(msg.encode())
    wire.update(changes)
    return msgpack.packb(wire, use_bin_type=True)


@pytest.mark.parametrize("change, reason", [
    ({"v": 99}, "unsupported version"),
    ({"kind": "motors"}, "message kind"),
    ({"coeffs": pack_array(np.full(33, np.nan, np.float32))}, "NaN"),
    ({"coeffs": pack_array(np.full(33, 1.5, np.float32))}, "above 1.0"),
    ({"coeffs": pack_array(np.zeros(32, np.float32))}, "does not match"),
    ({"coeffs": pack_array(np.zeros(33, np.float64))}, "dtype"),
    ({"frame_index": -1}, "outside"),
    ({"emotion": "bored"}, "not one of"),
    ({"utterance_id": 5}, "expected a string"),
])
def test_decoder_says_what_was_wrong(change, reason):
    with pytest.raises(DecodeError, match=reason):
        m.BlendshapeFrame.decode(_mutate(examples()[2], **change))


def test_truncated_array_bytes_and_missing_fields_are_rejected():
    msg = examples()[7]
    wire = msgpack.unpackb(msg.encode())
    wire["xy_px"]["data"] = wire["xy_px"]["data"][:-4]
    with pytest.raises(DecodeError, match="data bytes"):
        m.Landmarks.decode(msgpack.packb(wire))
    wire = msgpack.unpackb(msg.encode())
    del wire["face_present"]
    with pytest.raises(DecodeError, match="missing field 'face_present'"):
        m.Landmarks.decode(msgpack.packb(wire))


def test_motor_frame_ids_and_targets_must_pair_up():
    wire = msgpack.unpackb(examples()[3].encode())
    wire["targets"] = pack_array(np.zeros(3, np.float32))
    with pytest.raises(DecodeError, match="26 motor ids but 3 targets"):
        m.MotorFrame.decode(msgpack.packb(wire))


SCHEMA_LIST = list(m.SCHEMAS.values())
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(schema=st.sampled_from(SCHEMA_LIST), payload=st.binary(max_size=512))
def test_random_bytes_raise_only_decode_error(schema, payload):
    try:
        schema.decode(payload)
    except DecodeError:
        pass


@FUZZ
@given(data=st.data())
def test_mutated_valid_payloads_raise_only_decode_error(data):
    msg = data.draw(st.sampled_from(examples()))
    raw = bytearray(msg.encode())
    for _ in range(data.draw(st.integers(1, 8))):
        op = data.draw(st.sampled_from(["flip", "cut", "insert"]))
        i = data.draw(st.integers(0, max(len(raw) - 1, 0)))
        if op == "flip" and raw:
            raw[i] ^= data.draw(st.integers(1, 255))
        elif op == "cut":
            del raw[i:i + data.draw(st.integers(1, 16))]
        else:
            raw[i:i] = data.draw(st.binary(min_size=1, max_size=8))
    for schema in SCHEMA_LIST:  # also fed to the wrong decoder
        try:
            schema.decode(bytes(raw))
        except DecodeError:
            pass


json_like = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() | st.text(max_size=8)
    | st.binary(max_size=16),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12)


@FUZZ
@given(data=st.data())
def test_structurally_wrong_fields_raise_only_decode_error(data):
    """Valid msgpack, right kind and version, arbitrary values in every field."""
    msg = data.draw(st.sampled_from(examples()))
    wire = msgpack.unpackb(msg.encode())
    for key in data.draw(st.lists(st.sampled_from(sorted(wire)), min_size=1, max_size=3)):
        wire[key] = data.draw(json_like)
    try:
        type(msg).decode(msgpack.packb(wire, use_bin_type=True))
    except DecodeError:
        pass
