"""Reading a recording: one small topic through the chunk index against the streamed read,
and decoding by the file's embedded schema against this release's prebuilt classes.

Records the nominal 400-cycle recording (1000 rpm 10 Nm, ~48 s, the file of
``crankpress record --rpm 1000 --load 10 --cycles 400``) to a temporary MCAP, or takes
``--file``, then measures (median of ``--repeat`` runs, the two ways of each pair run
alternately so that each has the other next to it on this noisy machine):

(a) one small topic, ``/testbed/setpoint`` (one message, in the first chunk) and
    ``/raw/encoder/rev`` (one small message in every chunk), read with
    ``Recording.blocks`` (the chunk and message indexes of the summary) and streamed
    (``iter_messages(topics, indexed=False)``: every record of every chunk, as for a
    cut-off file);
(b) decoding every message of the file by a schema that is not byte-identical to this
    release's (the path of an older or newer file: classes built from the embedded
    FileDescriptorSet, fields matched by name) against this release's classes.

Prints the medians and the ratios (the median of the pairs' ratios).

    python bench/bench_reader.py [--cycles 400] [--repeat 7] [--file run.mcap]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from google.protobuf import descriptor_pb2
from mcap.reader import make_reader

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.recording import codec
from crankpress.recording.reader import open_recording

SMALL_TOPICS = ["/testbed/setpoint", "/raw/encoder/rev"]


def _seconds(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _pairs(first, second, repeat: int) -> tuple[float, float, float]:
    """Medians of ``first`` and ``second`` run alternately, and the median of their ratios."""
    a, b = [], []
    for _ in range(repeat):
        a.append(_seconds(first))
        b.append(_seconds(second))
    return statistics.median(a), statistics.median(b), statistics.median(x / y for x, y in zip(a, b))


def _other_schema(data: bytes) -> bytes:
    """The same FileDescriptorSet with another file name: not byte-identical to this
    release's schema, so decoding takes the file-schema path."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    fds.file[0].name = "bench/other.proto"
    return fds.SerializeToString(deterministic=True)


def bench(path: Path, repeat: int) -> None:
    rec = open_recording(path)
    for topic in SMALL_TOPICS:
        streamed, indexed, ratio = _pairs(lambda t=topic: list(rec.iter_messages([t], indexed=False)),
                                          lambda t=topic: rec.blocks(t), repeat)
        n = len(rec.blocks(topic))
        print(f"{topic:<20} {n:4d} messages: streamed {streamed * 1e3:7.1f} ms, indexed {indexed * 1e3:7.1f} ms"
              f" -> {ratio:5.1f}x faster with the chunk index")

    with open(path, "rb") as f:
        reader = make_reader(f)
        messages = [(schema.name, message.data) for schema, _, message in reader.iter_messages(log_time_order=False)]
        data = next(iter(reader.get_summary().schemas.values())).data
    other = _other_schema(data)
    names = sorted({name for name, _ in messages})
    own = {name: codec.decoder_for_schema(name, data) for name in names}
    by_file = {name: codec.decoder_for_schema(name, other) for name in names}

    def decode_all(decoders):
        for name, payload in messages:
            decoders[name](payload)

    t_own, t_file, ratio = _pairs(lambda: decode_all(own), lambda: decode_all(by_file), repeat)
    print(f"decoding all {len(messages)} messages: this release's classes {t_own * 1e3:.1f} ms, "
          f"classes of the file's schema {t_file * 1e3:.1f} ms (ratio file/own {1 / ratio:.3f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=400, help="engine cycles of the recording made")
    ap.add_argument("--repeat", type=int, default=7, help="repetitions; the median is reported")
    ap.add_argument("--file", type=Path, help="read this recording instead of making one")
    args = ap.parse_args()
    if args.file is not None:
        bench(args.file, args.repeat)
        return
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        record(SimTestBed(cycles=args.cycles, seed=0), path, progress=False)
        bench(path, args.repeat)


if __name__ == "__main__":
    main()
