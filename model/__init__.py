"""crankpress.model: not yet implemented (see the open issues)."""
