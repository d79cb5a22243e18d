"""MCAP files compared in tests, message for message (the official ``mcap`` reader)."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader


def messages_by_topic(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Every message of an MCAP file by topic: (log time, serialized bytes), in file order."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, m in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((m.log_time, bytes(m.data)))
    return out
