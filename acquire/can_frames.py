"""The crankpress tooth-time CAN frame layout: packing and unpacking.

A device (ECU, capture board) timestamps every crank-wheel tooth edge with a free-running
timer and streams the values in *tooth frames*, announced by a *status frame* that gives
the timer frequency and width and the wheel. The byte-level definition, enough to write
firmware from, is docs/can-frame-layout.md; this module is its executable form.

Classic CAN (``fd=False``): 8-byte tooth frames with two teeth each, low 24 timer bits.
CAN FD (``fd=True``): up to 14 teeth per frame, 32 timer bits, a tooth counter.
All multi-byte fields are little-endian.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "LAYOUT_VERSION",
    "FrameLayout",
    "StatusInfo",
    "FrameError",
    "pack_status",
    "unpack_status",
    "pack_classic",
    "unpack_classic",
    "pack_fd",
    "unpack_fd",
    "fd_length",
    "CLASSIC_TEETH",
    "FD_MAX_TEETH",
]

#: Layout version carried in byte 0 of the status frame.
LAYOUT_VERSION = 1
#: Teeth in a classic tooth frame (the last frame before the device stops may carry 1).
CLASSIC_TEETH = 2
#: Most teeth in one CAN FD tooth frame.
FD_MAX_TEETH = 14
#: Timer bits carried per tooth: classic frames 24, CAN FD frames 32.
CLASSIC_BITS, FD_BITS = 24, 32

# classic flags (byte 1)
FLAG_GAP_A, FLAG_GAP_B, FLAG_SINGLE = 0x01, 0x02, 0x04
_FD_LENGTHS = (8, 12, 16, 20, 24, 32, 48, 64)
_FD_HEADER = struct.Struct("<BBHHH")  # seq, n, gap mask, tooth counter, reserved
_STATUS = struct.Struct("<BBBBI")


class FrameError(ValueError):
    """A frame does not follow the layout (wrong length, bad counts, bad version)."""


@dataclass(frozen=True)
class FrameLayout:
    """Which CAN identifiers carry the tooth stream, and in which variant.

    Parameters
    ----------
    tooth_id : int
        Identifier of the tooth frames (default 0x3A0).
    status_id : int
        Identifier of the status frame (default 0x3A1).
    extended : bool
        29-bit identifiers.
    fd : bool
        CAN FD variant (tooth frames up to 64 bytes) instead of classic 8-byte frames.
    channel : str
        Name of the wheel in the recording (``/raw/teeth/<channel>``).
    """

    tooth_id: int = 0x3A0
    status_id: int = 0x3A1
    extended: bool = False
    fd: bool = False
    channel: str = "crank"

    @property
    def bits(self) -> int:
        """Timer bits carried per tooth in this variant."""
        return FD_BITS if self.fd else CLASSIC_BITS

    def to_dict(self) -> dict:
        return {"tooth_id": self.tooth_id, "status_id": self.status_id,
                "extended": self.extended, "fd": self.fd, "channel": self.channel,
                "layout_version": LAYOUT_VERSION, "timer_bits": self.bits}


@dataclass(frozen=True)
class StatusInfo:
    """Content of a status frame."""

    timer_hz: int
    bits: int
    teeth: int
    missing: int
    version: int = LAYOUT_VERSION


def pack_status(info: StatusInfo) -> bytes:
    """8-byte status frame payload."""
    return _STATUS.pack(info.version, info.bits, info.teeth, info.missing, int(info.timer_hz))


def unpack_status(data: bytes) -> StatusInfo:
    """Status frame payload -> :class:`StatusInfo` (raises :class:`FrameError`)."""
    if len(data) != 8:
        raise FrameError(f"status frame must have 8 data bytes, got {len(data)}")
    version, bits, teeth, missing, timer_hz = _STATUS.unpack(data)
    if version != LAYOUT_VERSION:
        raise FrameError(f"status frame layout version {version}, this reader knows {LAYOUT_VERSION}")
    if bits not in (CLASSIC_BITS, FD_BITS) or timer_hz == 0 or missing >= teeth:
        raise FrameError(f"status frame is inconsistent: bits={bits}, timer_hz={timer_hz}, "
                         f"teeth={teeth}, missing={missing}")
    return StatusInfo(timer_hz, bits, teeth, missing, version)


def pack_classic(seq: int, ticks: Sequence[int], gaps: Sequence[bool]) -> bytes:
    """8-byte classic tooth frame with one or two teeth.

    Parameters
    ----------
    seq : int
        Frame sequence counter (taken modulo 256).
    ticks : sequence of int
        Timer values of the teeth (taken modulo 2**24), one or two.
    gaps : sequence of bool
        Per tooth: first tooth after the missing-tooth gap.
    """
    n = len(ticks)
    if n not in (1, 2) or len(gaps) != n:
        raise FrameError(f"a classic tooth frame carries 1 or 2 teeth, got {n}")
    flags = (FLAG_GAP_A if gaps[0] else 0) | (FLAG_SINGLE if n == 1 else 0)
    if n == 2 and gaps[1]:
        flags |= FLAG_GAP_B
    a = int(ticks[0]) & 0xFFFFFF
    b = int(ticks[1]) & 0xFFFFFF if n == 2 else 0
    return bytes((seq & 0xFF, flags)) + a.to_bytes(3, "little") + b.to_bytes(3, "little")


def unpack_classic(data: bytes) -> tuple[int, list[int], list[bool]]:
    """Classic tooth frame -> ``(seq, ticks list, gaps list)``."""
    if len(data) != 8:
        raise FrameError(f"classic tooth frame must have 8 data bytes, got {len(data)}")
    seq, flags = data[0], data[1]
    if flags & 0xF8:
        raise FrameError(f"classic tooth frame has reserved flag bits set (0x{flags:02x})")
    a = int.from_bytes(data[2:5], "little")
    if flags & FLAG_SINGLE:
        return seq, [a], [bool(flags & FLAG_GAP_A)]
    b = int.from_bytes(data[5:8], "little")
    return seq, [a, b], [bool(flags & FLAG_GAP_A), bool(flags & FLAG_GAP_B)]


def fd_length(n_teeth: int) -> int:
    """Smallest CAN FD data length holding ``n_teeth`` teeth."""
    need = _FD_HEADER.size + 4 * n_teeth
    for length in _FD_LENGTHS:
        if length >= need:
            return length
    raise FrameError(f"{n_teeth} teeth do not fit one CAN FD frame (at most {FD_MAX_TEETH})")


def pack_fd(seq: int, tooth_counter: int, ticks: Sequence[int] | np.ndarray, gaps: Sequence[bool]) -> bytes:
    """CAN FD tooth frame with 1..14 teeth (32-bit timer values), zero-padded."""
    n = len(ticks)
    if not 1 <= n <= FD_MAX_TEETH or len(gaps) != n:
        raise FrameError(f"a CAN FD tooth frame carries 1..{FD_MAX_TEETH} teeth, got {n}")
    mask = 0
    for i, g in enumerate(gaps):
        if g:
            mask |= 1 << i
    head = _FD_HEADER.pack(seq & 0xFF, n, mask, tooth_counter & 0xFFFF, 0)
    body = np.asarray(ticks, dtype=np.uint64).astype("<u4").tobytes()
    out = head + body
    return out + bytes(fd_length(n) - len(out))


def unpack_fd(data: bytes) -> tuple[int, int, np.ndarray, list[bool]]:
    """CAN FD tooth frame -> ``(seq, tooth_counter, ticks ndarray uint32, gaps list)``."""
    if len(data) < _FD_HEADER.size:
        raise FrameError(f"CAN FD tooth frame too short ({len(data)} bytes)")
    seq, n, mask, counter, _ = _FD_HEADER.unpack_from(data)
    if not 1 <= n <= FD_MAX_TEETH or len(data) < _FD_HEADER.size + 4 * n:
        raise FrameError(f"CAN FD tooth frame claims {n} teeth in {len(data)} bytes")
    ticks = np.frombuffer(data, dtype="<u4", count=n, offset=_FD_HEADER.size)
    return seq, counter, ticks, [bool(mask >> i & 1) for i in range(n)]
