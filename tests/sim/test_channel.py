"""Sensor channel: binary framing round trips, corruption is refused, pub/sub over loopback."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sim.channel import (
    DTYPES,
    HEADER,
    ChannelError,
    FrameReader,
    SensorPublisher,
    SensorSubscriber,
    encode,
)

_dtypes = st.sampled_from(list(DTYPES.values()))
_arrays = _dtypes.flatmap(lambda dt: hnp.arrays(dt, hnp.array_shapes(min_dims=0, max_dims=3, max_side=6)))
_names = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12)


@settings(max_examples=80, deadline=None)
@given(
    topic=_names,
    seq=st.integers(0, 2**32 - 1),
    stamp=st.floats(allow_nan=False),
    arrays=st.dictionaries(_names, _arrays, max_size=4),
    split=st.integers(1, 50),
)
def test_round_trip_in_pieces(topic: str, seq: int, stamp: float, arrays: dict, split: int) -> None:
    data = encode(topic, seq, stamp, arrays) * 2
    reader = FrameReader()
    got = []
    for i in range(0, len(data), split):
        got += reader.feed(data[i : i + split])
    assert len(got) == 2
    for m in got:
        assert (m.topic, m.seq, m.stamp) == (topic, seq, stamp)
        assert set(m.arrays) == set(arrays)
        for k, a in arrays.items():
            assert m.arrays[k].shape == a.shape and m.arrays[k].dtype == a.dtype.newbyteorder("=")
            np.testing.assert_array_equal(m.arrays[k], a)


@settings(max_examples=60, deadline=None)
@given(pos=st.integers(0, 200), byte=st.integers(0, 255))
def test_corruption_is_detected(pos: int, byte: int) -> None:
    data = bytearray(encode("depth", 3, 1.5, {"depth": np.arange(12, dtype=np.float32).reshape(3, 4)}))
    pos = pos % len(data)
    if data[pos] == byte:
        return
    data[pos] = byte
    reader = FrameReader()
    try:
        out = reader.feed(bytes(data))
    except ChannelError:
        return
    # a corrupted length field can only make the reader wait for more bytes
    assert out == []


def test_bad_inputs() -> None:
    with pytest.raises(ChannelError, match="dtype"):
        encode("x", 0, 0.0, {"a": np.zeros(2, dtype=np.complex64)})
    with pytest.raises(ChannelError, match="magic"):
        FrameReader().feed(b"XXXX" + bytes(HEADER.size))
    bad_version = bytearray(encode("x", 0, 0.0, {}))
    bad_version[4] = 9
    with pytest.raises(ChannelError, match="version"):
        FrameReader().feed(bytes(bad_version))
    with pytest.raises(ValueError, match="host:port"):
        SensorSubscriber("nowhere")


def test_truth_flag_and_pubsub_bundles() -> None:
    pub = SensorPublisher("127.0.0.1", 0)
    assert pub.port > 0
    sub = SensorSubscriber(pub.address)
    try:
        deadline = time.monotonic() + 5
        while pub.subscribers == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        for seq in range(3):
            pub.publish("scan", seq, seq * 0.1, {"ranges": np.full(72, float(seq))})
            pub.publish("truth", seq, seq * 0.1, {"pos": np.zeros(3)}, truth=True)
            pub.end_tick(seq, seq * 0.1)
        first = sub.read_bundle(timeout_s=5.0, latest=False)
        assert first is not None and first.seq == 0
        assert first.messages["truth"].is_truth and not first.messages["scan"].is_truth
        time.sleep(0.2)
        newest = sub.read_bundle(timeout_s=5.0, latest=True)
        assert newest is not None and newest.seq == 2
        np.testing.assert_array_equal(newest.array("scan", "ranges"), np.full(72, 2.0))
        m = sub.recv(timeout_s=1.0)
        assert m is not None and m.topic == "scan"
    finally:
        sub.close()
        pub.close()


def test_header_layout_is_documented() -> None:
    data = encode("imu", 7, 2.5, {"vz": np.array([0.1])})
    magic, ver, flags, tlen, seq, stamp, blen = HEADER.unpack_from(data, 0)
    assert (magic, ver, flags, tlen, seq, stamp) == (b"CSAR", 1, 0, 3, 7, 2.5)
    assert len(data) == HEADER.size + tlen + blen + 4
    (n,) = struct.unpack_from("<H", data, HEADER.size + tlen)
    assert n == 1
