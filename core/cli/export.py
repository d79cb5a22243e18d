"""``crankpress export``: a recording in the formats of the field's tools: MDF4 (asammdf,
:mod:`crankpress.process.mdf_export`), and a processed recording's per-cycle table or its
angle-domain traces as Parquet or CSV (:mod:`crankpress.process.cycle_table`).

One call writes one file: ``--what cycles`` (default) or ``--what traces`` for Parquet and CSV;
an MDF4 file holds the whole recording.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .options import add_command, add_input, add_output, add_overwrite, beside_input, output_or_default

if TYPE_CHECKING:
    from ..recording.output import OutputKind

#: ``--format`` choices, and the suffix of each (its OutputKind's: ``.parquet``, ``.csv``, ``.mf4``).
FORMATS = ("parquet", "csv", "xlsx", "mdf4")
#: ``--format`` when neither it nor ``-o``'s suffix says.
DEFAULT_FORMAT = "parquet"
#: ``--what`` choices of Parquet and CSV, and the default name's tag of each
#: (``x_processed.mcap`` -> ``x_processed_cycles.parquet``).
WHAT_TAGS = {"cycles": "_cycles", "traces": "_traces"}


def add_export(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "export", run_export,
        help="write a recording as MDF4, or a processed recording's per-cycle table or traces as Parquet, CSV "
             "or an Excel workbook",
        description=(
            "Write a recording in a format the test bed's tools read. --format parquet, csv or xlsx: a "
            "processed recording's per-cycle table (--what cycles: one row per cycle and cylinder, "
            "every figure of /derived/cycles, the operating point and the source's SHA-256; with "
            "--prediction the reconstructed figures beside the measured) or its angle-domain traces "
            "in long form (--what traces: one row per cycle, cylinder and crank angle: theta_deg, "
            "pressure_bar, omega_rad_s, alpha_rad_s2; speed and acceleration NaN where the recording "
            "has no crank kinematics, as an angle-domain import). --format mdf4: the whole recording "
            "(raw channels on a time master, derived traces on an angle master, the per-cycle "
            "figures, the metadata), for asammdf, CANape, INCA. The columns: docs/batch.md."
        ),
        epilog=(
            "examples:\n"
            "  crankpress export recordings/nominal_processed.mcap -o nominal_cycles.parquet\n"
            "  crankpress export run_processed.mcap --format csv --what traces -o run_traces.csv\n"
            "  crankpress export run_processed.mcap --prediction run_pred.mcap -o run_cycles.parquet\n"
            "  crankpress export run_processed.mcap -o run_cycles.xlsx\n"
            "  crankpress export run_processed.mcap --format mdf4 -o run.mf4"
        ),
    )
    add_input(p, "file", expects="a .mcap recording (processed, for parquet, csv and xlsx)",
              help="recording (.mcap; processed by `crankpress process` for parquet, csv and xlsx)")
    suffixes = [_kind(f).suffix for f in FORMATS]
    p.add_argument("--format", choices=FORMATS, default=None,
                   help=f"file format (default: the one -o's suffix names, {', '.join(suffixes[:-1])} or "
                        f"{suffixes[-1]}; {DEFAULT_FORMAT} without -o); a suffix of another format is refused")
    p.add_argument("--what", choices=tuple(WHAT_TAGS), default=None,
                   help="parquet, csv and xlsx: the per-cycle table (cycles, the default) or the traces in long "
                        "form (xlsx: up to the 1048575 rows of a sheet)")
    add_input(p, "--prediction", expects="a `crankpress predict` output (.mcap)", default=None, metavar="PRED",
              help="parquet, csv and xlsx, --what cycles: a `crankpress predict` output of FILE; its figures join "
                   "as reconstructed_<figure>")
    from ..recording.output import OutputKind

    add_output(p, f"output file ({beside_input(OutputKind.PARQUET, WHAT_TAGS['cycles'], 'x_processed.mcap')}; "
                  f"{WHAT_TAGS['traces']}.parquet with --what traces, .csv with --format csv, .xlsx with --format "
                  "xlsx, "
                  f"{OutputKind.MDF4.suffix} with --format mdf4)")
    add_overwrite(p)


def _kind(fmt: str) -> OutputKind:
    from ..recording.output import OutputKind

    return {"parquet": OutputKind.PARQUET, "csv": OutputKind.CSV, "xlsx": OutputKind.XLSX, "mdf4": OutputKind.MDF4}[fmt]


def output_format(fmt: str | None, output: Path | None) -> str:
    """The format ``export`` writes: ``--format`` (``fmt``), else the one ``-o``'s suffix names
    (:data:`FORMATS` by their OutputKind's suffix), else :data:`DEFAULT_FORMAT` without ``-o``.

    Raises
    ------
    ValueError
        ``-o``'s suffix is another format's than ``--format`` (a Parquet file named ``.csv``), or,
        without ``--format``, names none of them (says what to name it or to pass).
    """
    if output is None:
        return fmt or DEFAULT_FORMAT
    named = {_kind(f).suffix: f for f in FORMATS}.get(output.suffix.lower())
    if fmt is not None and named is not None and named != fmt:
        raise ValueError(f"-o {output}: --format {fmt} writes {_kind(fmt)}, and its suffix {output.suffix} says "
                         f"{_kind(named)}; name it {output.with_suffix(_kind(fmt).suffix).name}, or pass --format "
                         f"{named} (or leave --format out: the suffix gives it)")
    if fmt is None and named is None:
        suffixes = [_kind(f).suffix for f in FORMATS]
        raise ValueError(f"-o {output}: its suffix names no format of export; name a {', '.join(suffixes[:-1])} or "
                         f"{suffixes[-1]} file, or pass --format {'|'.join(FORMATS)}")
    return fmt or named  # type: ignore[return-value]


def run_export(args: argparse.Namespace) -> int:
    from ..recording.output import OutputKind

    args.format = output_format(args.format, args.output)
    if args.format == "mdf4":
        for flag, value in (("--what", args.what), ("--prediction", args.prediction)):
            if value is not None:
                raise ValueError(f"{flag}: an MDF4 file holds the whole recording (its traces, figures and "
                                 f"metadata); leave {flag} out, or choose --format parquet, csv or xlsx")
        out = output_or_default(args, args.file, OutputKind.MDF4)
        from ..process.mdf_export import export_mdf4

        print(export_mdf4(args.file, out, overwrite=args.overwrite))
        return 0
    what = args.what or "cycles"
    if args.prediction is not None and what != "cycles":
        raise ValueError("--prediction: the reconstructed figures join the per-cycle table; leave it out with "
                         "--what traces")
    kind = _kind(args.format)
    out = output_or_default(args, args.file, kind, WHAT_TAGS[what])
    from ..recording.output import check_output

    inputs = tuple(p for p in (args.file, args.prediction) if p is not None)
    check_output(out, inputs=inputs, overwrite=args.overwrite, what=kind)  # before reading a large file
    from ..process.cycle_table import cycle_table, recording_key, trace_batches, trace_schema, write_table

    name = recording_key(Path(args.file), Path(args.file).parent)
    if what == "cycles":
        table = cycle_table(args.file, recording=name, predicted=args.prediction)
        write_table(table, out, fmt=args.format, inputs=inputs, overwrite=args.overwrite, sheet=what)
        print(f"wrote {out}: {table.num_rows} rows (cycle x cylinder), {table.num_columns} columns")
        return 0
    counted = [0]

    def counting(batches: Iterator[Any]) -> Iterator[Any]:
        for b in batches:
            counted[0] += b.num_rows
            yield b

    schema = trace_schema()
    write_table(counting(trace_batches(args.file, recording=name)), out, fmt=args.format, schema=schema,
                inputs=inputs, overwrite=args.overwrite, sheet=what)
    print(f"wrote {out}: {counted[0]} rows (cycle x cylinder x crank angle), {len(schema)} columns")
    return 0


COMMANDS = (add_export,)
