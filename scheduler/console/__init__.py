"""The operator console: a page the engine serves at ``/console/`` (``static/``, found
by ``scheduler.api.settings.console_dir``).

Plain HTML, CSS and JavaScript, nothing fetched from elsewhere, so it works on a site
network with no internet. It reads ``GET /status`` (live over ``GET /live``, or polled
when that fails), ``GET /timeline.svg`` and ``GET /log``, and drives the cameras through
``POST /control``, ``/hold``, ``/release``, ``/pause`` and ``/resume``; docs/console.md
says what it shows and how it logs in.
"""
