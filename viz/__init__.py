"""crankpress.viz: Rerun logging of recordings, processing and training, and matplotlib
pictures of them (:mod:`crankpress.viz.plot`; see docs/viewer.md).

Imports only crankpress.recording, conventions and engine: the front door
(:mod:`crankpress.cli.viewer`, :mod:`crankpress.cli.plot`, demo) runs the stages and hands viz their blocks and arrays.
"""
