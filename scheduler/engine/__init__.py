"""The automation engine: triggers, runners, ownership of cameras, fail-safe relays.

``runtime.Engine`` is the daemon (``bbv run``); around it, one concern per module::

    ownership   PURE: who drives each camera (tour < maintenance < pause < alarm < manual
                < alarm ranked above manual < safety)
    alarms      PURE: which alarms an event fires, how long each holds, MQTT triggers
    runner      one camera's part of a compiled occurrence: feed, pause, resume
    manual      manual sessions, holds, timed stops and OFFs
    safety      relay journal protocol, watchdog, OFF/stop/home at start and shutdown
    buses       one arbiter + guard per bus, its events, making it safe at start
    triggers    calendar occurrences as APScheduler DateTrigger jobs
    sources     definitions from the database or from files, and their generation
    recorder    runs, audit and relay journal writes off the wire's threads
    status      the status dict of ``GET /status``
    console     what the operator console reads: the day's timeline, the journals
    drawing     a day's timeline picture, drawn in a process of its own
    control     the HTTP control API (server and client)
    daemon      ``bbv run``: database, leases, API, signals, live view
    testing     a fake-clock rig: engine + arbiters + simulated line

Import the module you need; this package imports nothing, so ``bbv control`` stays quick.
"""
