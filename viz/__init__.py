"""crankpress.viz: Rerun logging of recordings, processing and training; playback (see docs/viewer.md)."""
