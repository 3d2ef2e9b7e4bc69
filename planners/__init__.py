"""Reference-trajectory planners (ruckig lookahead, stop-and-go)."""
