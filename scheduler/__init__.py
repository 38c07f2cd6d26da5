"""bbv-scheduler: tours as code for BBV RS422 pan/tilt/zoom telemetry.

Layers, bottom up: ``protocol`` (pure codec), ``bus`` (pacing, transports, the
arbiter), ``sim`` (virtual receivers), ``tour`` (schema, calendar, compiler),
``store`` (database), ``engine`` (the daemon), ``cli`` (the ``bbv`` command).
"""

__version__ = "0.1.0"
