"""Simulated RX457/RX557 receivers on a simulated line."""
