"""The automation engine: triggers, runners, ownership of cameras, fail-safe relays."""
