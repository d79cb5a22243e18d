"""The engine description at the front door: ``engine-config`` and the ``--engine`` option
that import, record, process, train, evaluate and predict share (docs/engine.md)."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from .options import add_command, add_input, add_output, add_overwrite

if TYPE_CHECKING:
    from ..engine_description import EngineDescription
    from ..recording.info import RecordingInfo

__all__ = ["add_engine_config", "add_engine_option", "add_engine_override", "engine_override", "check_against",
           "resolve_for", "test_point_section"]


def add_engine_option(parser: argparse._ActionsContainer, what: str = "the recording's engine metadata", *,
                      checked: bool = True) -> None:
    """``--engine ENGINE.toml``: an engine description that overrides ``what``; ``checked``: it is
    checked against a recording's own engine, and ``--engine-override`` (:func:`add_engine_override`)
    comes with it (not on record / import, where the description becomes the recording's engine)."""
    add_input(parser, "--engine", expects="an engine description .toml (from `crankpress engine-config`)",
              help=f"engine description (TOML, docs/engine.md; `crankpress engine-config` writes one); "
                   f"overrides {what}")
    if checked:
        add_engine_override(parser)


def add_engine_override(parser: argparse._ActionsContainer) -> None:
    """``--engine-override``: use ``--engine`` even where it contradicts the recording's own engine."""
    parser.add_argument("--engine-override", action="store_true",
                        help="use --engine even where it contradicts the recording's own engine (cylinders, "
                             "firing order, encoder ppr); without it such a description is refused")


def engine_override(args: argparse.Namespace, against: RecordingInfo | dict | None = None
                    ) -> EngineDescription | None:
    """The :class:`~crankpress.engine_description.EngineDescription` of ``--engine`` (None when not
    given), checked against the engine of ``against`` (a recording's info or metadata) unless
    ``--engine-override``: see :func:`check_against`."""
    from ..engine_description import load_engine

    path = getattr(args, "engine", None)
    if path is None:
        return None
    desc = load_engine(path)
    if against is not None:
        check_against(args, desc, against)
    return desc


def check_against(args: argparse.Namespace, desc: EngineDescription | None, against: RecordingInfo | dict) -> None:
    """Refuse ``desc`` (the ``--engine`` of ``args``; None: nothing to check) where it contradicts
    the engine of ``against`` (a recording's info or metadata), unless ``--engine-override``
    (:func:`~crankpress.process.offline.check_engine_against`)."""
    if desc is None or getattr(args, "engine_override", False):
        return
    from ..process.offline import check_engine_against
    from ..recording.info import RecordingInfo

    info = against if isinstance(against, RecordingInfo) else RecordingInfo.from_metadata(against)
    check_engine_against(desc, info, f"--engine {args.engine}")


def resolve_for(metadata: dict, override: EngineDescription | None = None, *,
                warn: bool = True) -> tuple[EngineDescription, str]:
    """The engine to use for a recording's metadata and its provenance note (``override`` >
    the recording's :class:`~crankpress.recording.info.RecordingInfo` engine > the defaults);
    with ``warn``, one stderr line when nothing describes the engine (:func:`warn_default_engine`)."""
    from ..process.offline import engine_provenance
    from ..recording.info import RecordingInfo

    info = RecordingInfo.from_metadata(metadata)
    desc = override if override is not None else info.engine
    if warn:
        warn_default_engine(desc)
    return desc, engine_provenance(info, override)


def warn_default_engine(desc: EngineDescription) -> None:
    """One stderr line when ``desc`` is the built-in default (naming the defaults used)."""
    from ..engine_description import default_engine_warning

    if desc.is_default:
        print(default_engine_warning(desc), file=sys.stderr)


def test_point_section(desc: EngineDescription | None, speed_rpm: float | None = None,
                       load_nm: float | None = None) -> dict | None:
    """The ``test_point`` metadata section of an imported or hardware recording: ``--rpm`` /
    ``--load`` first, then the description's ``[operating_point]``; None when neither says."""
    op = dict(desc.operating_point) if desc is not None else {}
    if speed_rpm is not None:
        op["speed_rpm"] = float(speed_rpm)
    if load_nm is not None:
        op["load_nm"] = float(load_nm)
    if not op:
        return None
    tp = {"mode": op.get("mode", "test_point")}
    tp.update({k: op[k] for k in ("speed_rpm", "load_nm") if k in op})
    return tp


def add_engine_config(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "engine-config", run_engine_config,
        help="write the default engine description (TOML) to edit for your engine",
        description=(
            "Write the engine description crankpress uses when a recording does not say "
            "otherwise: bore, stroke, con-rod, compression ratio, cylinders and firing order, "
            "the TDC offset of the encoder index, the encoder, pegging, sensors and the "
            "operating point, each key commented (docs/engine.md). Edit it and pass it with "
            "--engine to import, record, process, train, evaluate or predict, or copy its "
            "[engine] table into an import mapping."
        ),
        epilog="example:\n  crankpress engine-config -o engine.toml\n"
               "  crankpress process run.mcap --engine engine.toml -o run_processed.mcap",
    )
    add_output(p, "output .toml (default: print it, to read or to redirect; no file is written unasked)")
    add_overwrite(p)


def run_engine_config(args: argparse.Namespace) -> int:
    from ..engine_description import EngineDescription

    text = EngineDescription().to_toml()
    if args.output is None:
        print(text, end="")
        return 0
    from ..recording.output import OutputKind, atomic_output, check_output

    check_output(args.output, overwrite=args.overwrite, what=OutputKind.ENGINE)
    with atomic_output(args.output, overwrite=args.overwrite, what=OutputKind.ENGINE) as tmp:
        tmp.write_text(text)
    print(f"wrote {args.output}")
    return 0


COMMANDS = (add_engine_config,)
