"""The tooth-frame layout: pack/unpack round trips and refusal of malformed frames."""

import numpy as np
import pytest

from crankpress.acquire import can_frames as cf


def test_classic_roundtrip_two_and_one_teeth():
    data = cf.pack_classic(255, [0xABCDEF12, 0x00123456], [True, False])
    assert len(data) == 8 and data[0] == 255 and data[1] == cf.FLAG_GAP_A
    assert data[2:5] == bytes([0x12, 0xEF, 0xCD])  # low 24 bits, little-endian
    assert cf.unpack_classic(data) == (255, [0xCDEF12, 0x123456], [True, False])
    single = cf.pack_classic(7, [5], [False])
    assert cf.unpack_classic(single) == (7, [5], [False])
    with pytest.raises(cf.FrameError, match="8 data bytes"):
        cf.unpack_classic(data[:7])
    with pytest.raises(cf.FrameError, match="reserved flag"):
        cf.unpack_classic(bytes([0, 0x80]) + bytes(6))


def test_fd_roundtrip_and_lengths():
    ticks = np.array([1, 2**32 - 1, 77, 123456789], dtype=np.uint64)
    data = cf.pack_fd(3, 65535, ticks, [False, True, False, False])
    assert len(data) == cf.fd_length(4) == 24
    seq, counter, got, gaps = cf.unpack_fd(data)
    assert (seq, counter, gaps) == (3, 65535, [False, True, False, False])
    assert got.tolist() == ticks.tolist()
    assert cf.fd_length(14) == 64
    with pytest.raises(cf.FrameError, match="1..14"):
        cf.pack_fd(0, 0, np.zeros(15), [False] * 15)
    with pytest.raises(cf.FrameError, match="claims"):
        cf.unpack_fd(bytes([0, 9]) + bytes(10))


def test_status_roundtrip_and_checks():
    info = cf.StatusInfo(10_000_000, 24, 60, 2)
    assert cf.unpack_status(cf.pack_status(info)) == info
    bad = bytearray(cf.pack_status(info))
    bad[0] = 9
    with pytest.raises(cf.FrameError, match="version 9"):
        cf.unpack_status(bytes(bad))
    with pytest.raises(cf.FrameError, match="inconsistent"):
        cf.unpack_status(cf.pack_status(cf.StatusInfo(10_000_000, 24, 2, 2)))
