"""Integrations at the engine's edge (MQTT, Home Assistant discovery).

They talk to the engine through the control interface the HTTP API uses
(:class:`scheduler.engine.control.ControlTarget`); the engine knows nothing of them.
Nothing here is imported unless the site asks for it.
"""
