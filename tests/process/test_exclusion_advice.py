"""What `process` advises when tooth-wheel revolutions are excluded depends on the source."""

import pytest

from crankpress.process.offline import ProcessSummary, exclusion_advice, format_summary
from crankpress.recording.info import RecordingInfo


@pytest.mark.parametrize("kind, says, never", [
    ("sampled_wheel", ["thresholds", "auto_hysteresis", "falling", "glitch_us"], ["device"]),
    ("tooth_wheel", ["edge list", "falling", "glitch_us", "teeth/missing"], ["threshold", "hysteresis"]),
    ("can_frames", ["CAN", "fault flags", "frames lost"], ["threshold", "falling", "glitch_us"]),
])
def test_the_advice_names_what_applies_to_the_source(tmp_path, kind, says, never):
    info = RecordingInfo.from_metadata({"source": {"name": "x", "kind": kind}}, ["/raw/teeth/crank"])
    s = ProcessSummary(path=tmp_path / "p.mcap", advice=exclusion_advice(info),
                       excluded_revolutions=["revolution 3: tooth glitch: interval into tooth 20 is 0.50x its "
                                             "expected ratio (an extra edge: noise or a double edge; or a displaced "
                                             "edge)"])
    text = format_summary(s)
    assert "1 revolution excluded, e.g. revolution 3" in text
    assert all(w in text for w in says), text
    assert not any(w in text for w in never), text


def test_an_encoder_recording_gets_no_wheel_advice():
    assert exclusion_advice(RecordingInfo.from_metadata({"source": {"name": "x", "kind": "encoder"}})) == ""
