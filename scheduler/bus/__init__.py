"""The telemetry line: wire-time pacing, transports, and the single-writer arbiter."""
