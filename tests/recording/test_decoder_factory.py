"""crankpress files decode with plain mcap: ``make_reader(f, decoder_factories=[DecoderFactory()])``."""

import dataclasses
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.records import Schema

from crankpress.recording.decoder import DecoderFactory
from crankpress.recording.reader import open_recording

GOLDEN = Path(__file__).resolve().parents[2] / "recordings" / "golden" / "sim_v1.mcap"


def _equal(a, b) -> bool:
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
                return False
        elif isinstance(x, tuple) and x and dataclasses.is_dataclass(x[0]):
            if len(x) != len(y) or not all(_equal(p, q) for p, q in zip(x, y)):
                return False
        elif x != y and not (isinstance(x, float) and np.isnan(x) and np.isnan(y)):
            return False
    return True


def test_every_message_of_the_golden_file_decodes_to_the_reader_block():
    expected = list(open_recording(GOLDEN).iter_messages())
    with open(GOLDEN, "rb") as f:
        got = [(channel.topic, message.log_time, block)
               for _, channel, message, block in make_reader(f, decoder_factories=[DecoderFactory()])
               .iter_decoded_messages(log_time_order=False)]
    assert len(got) == len(expected) > 50
    assert {t for t, _, _ in got} == {t for t, _, _ in expected}
    key = lambda item: (item[0], item[1])  # noqa: E731 - sort key
    for (t1, ns1, b1), (t2, ns2, b2) in zip(sorted(got, key=key), sorted(expected, key=key)):
        assert (t1, ns1) == (t2, ns2)
        assert _equal(b1, b2), (t1, ns1)


def _schema(name: str) -> Schema:
    return Schema(id=1, name=name, encoding="protobuf", data=b"")


def test_foreign_schemas_are_left_to_other_factories():
    factory = DecoderFactory()
    assert factory.decoder_for("json", None) is None
    assert factory.decoder_for("protobuf", _schema("foxglove.Log")) is None
    assert factory.decoder_for("protobuf", _schema("crankpress.v1.NoSuchMessage")) is None
    assert factory.decoder_for("protobuf", _schema("crankpress.v1.AnalogBlock")) is not None
