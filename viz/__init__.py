"""crankpress.viz: Rerun logging of recordings, processing and training (see docs/viewer.md).

Imports only crankpress.recording, conventions and engine: the front door
(:mod:`crankpress.cli.viewer`, demo) runs the stages and hands viz their blocks and arrays.
"""
