"""Every CLI default is the default of the dataclass (or function) its value ends up in.

Each command is parsed with no options (only its required positionals and ``-o``) and its
defaults are compared with the fields they feed, so a default changed in one place and
not in the other fails here. The one intended exception, the study's ``None`` ("not
given", so that ``--quick`` can supply its own values), is checked through the settings
``run_study_cmd`` actually builds.
"""

import dataclasses
import inspect
from pathlib import Path

import pytest

from crankpress.acquire.can_frames import FrameLayout
from crankpress.acquire.can_import import CanLogSource
from crankpress.acquire.can_source import CanToothSource, layout_from_args
from crankpress.acquire.csv_import import CsvSource
from crankpress.acquire.sim.config import AdcConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.acquire.tdms_import import TdmsSource
from crankpress.cli import build_parser
from crankpress.cli import study as study_module
from crankpress.cli.study import StudySettings
from crankpress.model.narx import NarxConfig
from crankpress.model.ragd import RagdConfig
from crankpress.model.workflow import DEFAULT_SPLIT, Split, train_bundle
from crankpress.process.calibration import calibrate_from_blocks
from crankpress.process.offline import process_recording
from crankpress.process.pipeline import PipelineConfig
from crankpress.process.tdc import METHODS_TOLERANCE_DEG
from crankpress.process.tooth_calibration import learn_tooth_angles


def parse(*argv):
    return build_parser().parse_args(list(argv))


def field(cls, name):
    """Default of the dataclass field ``name`` of ``cls`` (fails if there is no such field)."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    assert f.default is not dataclasses.MISSING, f"{cls.__name__}.{name} has no plain default"
    return f.default


def kw(func, name):
    """Default of the keyword argument ``name`` of ``func``."""
    default = inspect.signature(func).parameters[name].default
    assert default is not inspect.Parameter.empty, f"{func.__qualname__}({name}) has no default"
    return default


def test_train_defaults_are_the_model_configs():
    a = parse("train", "p.mcap", "-o", "m")
    assert a.hidden == field(NarxConfig, "n_hidden")
    assert a.input_delay == field(NarxConfig, "input_delay")
    assert a.output_delay == field(NarxConfig, "output_delay")
    assert a.epochs == field(RagdConfig, "n_epochs")
    assert a.schedule == field(RagdConfig, "block_schedule")
    assert a.block_cycles == field(RagdConfig, "cycles_per_epoch")
    assert a.mu == field(RagdConfig, "mu_v") == field(RagdConfig, "mu_w")
    assert a.seed == field(RagdConfig, "seed")
    # not given: the split is chosen (Split.choose), the default split on a long recording
    assert (a.train_cycles, a.val_cycles, a.gap) == (None, None, None)
    assert DEFAULT_SPLIT == tuple(kw(Split.sequential, k) for k in ("n_train", "n_val", "gap"))
    assert Split.choose(sum(DEFAULT_SPLIT) + 100).test.size == 100
    assert a.inputs == kw(train_bundle, "inputs")


def test_train_defaults_are_the_documented_protocol():
    """docs/model.md: the defaults follow `crankpress study` (100 rotating cycles, 1000 epochs)."""
    a = parse("train", "p.mcap", "-o", "m")
    s = StudySettings()
    train_cycles, val_cycles, gap = DEFAULT_SPLIT  # the split of a recording long enough for it
    assert (a.epochs, a.schedule, train_cycles, a.block_cycles, val_cycles) == \
        (s.epochs, s.schedule, s.train_cycles, s.block_cycles, s.val_cycles)
    assert train_cycles + val_cycles + gap == s.test_from
    assert (a.hidden, a.input_delay, a.output_delay, a.mu) == (s.hidden, s.input_delay, s.output_delay, s.mu)


@pytest.mark.parametrize("quick", [False, True])
def test_study_without_options_runs_the_study_settings(monkeypatch, quick):
    a = parse("study", "--overwrite", *(["--quick"] if quick else []))  # docs/results.md exists
    assert a.output == Path(field(StudySettings, "output"))
    assert a.work_dir == Path(field(StudySettings, "work_dir"))
    assert a.jobs == field(StudySettings, "jobs")
    got = []
    monkeypatch.setattr(study_module, "run_study", lambda s, progress=True, overwrite=False: got.append(s))
    assert a.func(a) == 0
    assert got == [StudySettings.quick_settings() if quick else StudySettings()]


def test_demo_seed_is_the_weight_and_simulator_seed():
    a = parse("demo")
    assert a.seed == field(RagdConfig, "seed") == kw(SimTestBed, "seed")


def test_record_defaults():
    a = parse("record")
    assert a.rpm == kw(SimTestBed, "speed_rpm")
    assert a.load == kw(SimTestBed, "load_nm")
    assert a.cycles == kw(SimTestBed, "cycles")
    assert a.seed == kw(SimTestBed, "seed")
    assert a.sample_rate is None  # the simulator's (or the --config file's) AdcConfig applies
    assert f"{field(AdcConfig, 'sample_rate_hz'):g}" in build_parser()._subparsers._group_actions[0] \
        .choices["record"].format_help()
    assert a.idle_timeout == kw(CanToothSource, "idle_timeout_s")
    assert layout_from_args(a) == FrameLayout()


def test_import_defaults():
    a = parse("import", "run.blf", "-o", "run.mcap")
    assert layout_from_args(a) == FrameLayout()
    assert a.bus_channel == kw(CanLogSource, "bus_channel")
    assert a.block_s == kw(CsvSource, "block_s") == kw(TdmsSource, "block_s")


def test_process_and_calibrate_defaults():
    a = parse("process", "run.mcap")
    assert a.step == field(PipelineConfig, "step_deg") == kw(process_recording, "step_deg")
    assert a.pegging == field(PipelineConfig, "pegging_method") == kw(process_recording, "pegging_method")
    a = parse("calibrate", "coast.mcap", "-o", "enc.json")
    assert a.min_speed == kw(calibrate_from_blocks, "min_speed_fraction")
    assert a.method == kw(learn_tooth_angles, "method")
    a = parse("tdc", "motored.mcap")
    assert a.tolerance == METHODS_TOLERANCE_DEG  # process's estimate of motored cycles accepts what tdc does


def test_every_help_text_renders():
    """`%(default)s` and f-string help texts format (a stray % would raise here)."""
    sub = build_parser()._subparsers._group_actions[0]
    for name, p in sub.choices.items():
        assert "usage:" in p.format_help(), name
