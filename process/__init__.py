"""crankpress.process: not yet implemented (see the open issues)."""
