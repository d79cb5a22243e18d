"""An mcap ``DecoderFactory`` for crankpress recordings, for any mcap user.

>>> import tempfile, pathlib
>>> from mcap.reader import make_reader
>>> from crankpress.recording.blocks import Marker
>>> from crankpress.recording.decoder import DecoderFactory
>>> from crankpress.recording.recorder import Recorder
>>> path = pathlib.Path(tempfile.mkdtemp()) / "run.mcap"
>>> with Recorder(path, metadata={}) as rec:
...     rec.write(Marker(0.5, "note", "hello", "/raw/adc", {}))
>>> with open(path, "rb") as f:
...     reader = make_reader(f, decoder_factories=[DecoderFactory()])
...     [(ch.topic, block) for _, ch, _, block in reader.iter_decoded_messages()]
[('/events', Marker(time_s=0.5, kind='note', detail='hello', topic='/raw/adc', extra={}))]

Each message decodes to the block dataclass of :mod:`crankpress.recording.blocks` (arrays
as numpy arrays, bit-exact), the same objects :func:`crankpress.recording.reader.open_recording`
yields, decoded like there with the schema the file embeds (an older or newer file's fields
are matched by name). Messages of other schemas are left to other factories
(``decoder_for`` returns None).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mcap.decoder import DecoderFactory as _McapDecoderFactory
from mcap.records import Schema

from .codec import BLOCK_CLASSES, decoder_for_schema
from .schema import MESSAGES, PACKAGE

__all__ = ["DecoderFactory"]


class DecoderFactory(_McapDecoderFactory):
    """Decodes ``protobuf`` messages whose schema is a ``crankpress.v1`` message into blocks.

    ``decoder_for`` raises :class:`crankpress.recording.codec.CodecError` (naming schema and
    field) for a crankpress schema this release cannot map onto its block.
    """

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != "protobuf" or schema is None or schema.encoding != "protobuf":
            return None
        package, _, name = schema.name.rpartition(".")
        if package != PACKAGE or name not in MESSAGES or name not in BLOCK_CLASSES:
            return None
        return decoder_for_schema(schema.name, bytes(schema.data))
