"""crankpress.viz: not yet implemented (see the open issues)."""
