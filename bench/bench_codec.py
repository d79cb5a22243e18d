"""Serialising and parsing blocks: the encoding plan against protobuf's message objects.

Records a simulated recording at the nominal test point (1000 rpm 10 Nm, ``--cycles``), processes
it into a derived file as ``crankpress process`` does, then measures in this thread (CPU time,
``time.thread_time``, the minimum of ``--repeat`` passes):

* per derived block type: ``codec.encode`` (the plan) and ``codec.encode_reference`` (protobuf),
  µs per block, and the bytes they write compared (they must be equal);
* writing every derived block through a :class:`~crankpress.recording.recorder.Recorder` (what
  the writer thread of ``crankpress process`` does), with the plan and with the reference;
* per raw block type read by the processing: ``codec.decode`` against parsing the whole message
  with protobuf (the path without the AnalogBlock split).

    python bench/bench_codec.py [--cycles 400] [--repeat 7]
"""

from __future__ import annotations

import argparse
import collections
import functools
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.offline import process_file
from crankpress.recording import codec
from crankpress.recording.recorder import Recorder
from crankpress.recording.schema import CLASSES

RAW = ("AnalogBlock", "CounterBlock")


def messages(path: Path) -> dict[str, list[bytes]]:
    """The message bytes of a recording, by message name."""
    out: dict[str, list[bytes]] = collections.defaultdict(list)
    with open(path, "rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages():
            out[schema.name.rpartition(".")[2]].append(bytes(message.data))
    return out


def best(fn, items, repeat: int) -> float:
    """Least CPU time of ``repeat`` passes of ``fn`` over ``items``, s."""
    times = []
    for _ in range(repeat):
        t0 = time.thread_time()
        for item in items:
            fn(item)
        times.append(time.thread_time() - t0)
    return min(times)


def parse_whole(name: str):
    plan = codec._PLANS[name]

    def decode(data: bytes) -> object:
        msg = CLASSES[name]()
        msg.ParseFromString(data)
        return codec._unfill(msg, plan)

    return decode


def write_all(blocks: list, path: Path) -> float:
    t0 = time.thread_time()
    with Recorder(path, {"bench": {}}) as rec:
        for block in blocks:
            rec.write(block)
    return time.thread_time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        raw, derived = Path(tmp) / "raw.mcap", Path(tmp) / "derived.mcap"
        record(SimTestBed(speed_rpm=1000.0, load_nm=10.0, cycles=args.cycles, seed=0), raw, progress=False)
        process_file(raw, derived)
        raw_messages, derived_messages = messages(raw), messages(derived)
        print(f"{args.cycles} cycles; CPU time of this thread, least of {args.repeat} passes")
        print(f"{'encode':18s} {'blocks':>6s} {'plan us':>9s} {'protobuf us':>12s} {'ratio':>6s}  same bytes")
        blocks = []
        for name, datas in sorted(derived_messages.items()):
            items = [codec.decode(name, d) for d in datas]
            blocks += items
            plan, ref = best(codec.encode, items, args.repeat), best(codec.encode_reference, items, args.repeat)
            same = all(codec.encode(b) == d for b, d in zip(items, datas, strict=True))
            print(f"{name:18s} {len(items):6d} {plan / len(items) * 1e6:9.2f} {ref / len(items) * 1e6:12.2f} "
                  f"{ref / plan:6.2f}  {same}")
        planned = min(write_all(blocks, Path(tmp) / f"p{i}.mcap") for i in range(args.repeat))
        encode = codec.encode
        codec.encode = codec.encode_reference  # the Recorder calls codec.encode
        try:
            reference = min(write_all(blocks, Path(tmp) / f"r{i}.mcap") for i in range(args.repeat))
        finally:
            codec.encode = encode
        print(f"writing the {len(blocks)} derived blocks (Recorder): plan {planned:.3f} s, "
              f"protobuf {reference:.3f} s, ratio {reference / planned:.2f}")
        print(f"{'decode':18s} {'blocks':>6s} {'decode us':>9s} {'parse whole us':>15s} {'ratio':>6s}")
        for name in RAW:
            datas = raw_messages[name]
            ours = best(functools.partial(codec.decode, name), datas, args.repeat)
            whole = best(parse_whole(name), datas, args.repeat)
            print(f"{name:18s} {len(datas):6d} {ours / len(datas) * 1e6:9.2f} {whole / len(datas) * 1e6:15.2f} "
                  f"{whole / ours:6.2f}")


if __name__ == "__main__":
    main()
