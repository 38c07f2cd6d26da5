"""The MQTT bridge: the engine's state out, commands and alarm triggers in (paho-mqtt 2).

Three threads, none of them the engine's:

- paho's network loop (``loop_start``): connects, reconnects with back-off
  (``reconnect_delay_set``), and calls :meth:`MqttBridge._on_message`, which only
  parses a message and queues it: a command waits for its frame to leave (up to
  1.5 s), and the network loop must never wait on the engine;
- the worker, which hands queued commands and events to the engine in arrival order
  through the control interface (:mod:`scheduler.engine.control`), so an MQTT command
  is checked exactly as an API command is; a refused one is logged and published on
  ``<prefix>/error``, and nothing a message says can stop the bridge;
- the publisher, which reads the engine's status every ``poll_s`` (0.5 s; sooner
  after a command) and publishes what changed: each camera's retained state, the
  pause state, and, on every (re)connect, availability and the Home Assistant
  discovery configs (:mod:`scheduler.integrations.discovery`). A site change (a
  new status generation) removes the configs and states of cameras that went, and
  re-reads the alarm triggers.

No stale command is replayed: the session is clean (MQTT 5, clean start, no session
kept), command subscriptions ask the broker not to send retained messages, and a
retained command that arrives anyway is ignored. Alarm triggers are subscribed with
their retained message, which is taken as the panel's state: a retained ON of a
trigger with an OFF payload (``while: active``) starts its alarm when the bridge has
not already seen that state (at start, or after a reconnect that missed the change),
and a retained OFF ends it; a retained message of a trigger without an OFF payload (a
moment, not a state) and a redelivery of the state last taken are ignored. The last will
publishes ``offline`` on the availability topic if the engine dies; a clean stop
publishes it itself. Nothing is published while disconnected (paho would queue it
and send stale states on reconnect); a reconnect republishes everything.

Only the daemon imports this module, and only when the site has an ``mqtt`` section.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import socket
import ssl
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import paho.mqtt.client as paho
from paho.mqtt.enums import CallbackAPIVersion
from paho.mqtt.properties import Properties
from paho.mqtt.reasoncodes import ReasonCode
from paho.mqtt.subscribeoptions import SubscribeOptions

from scheduler.clock import Clock, SystemClock
from scheduler.engine.metrics import MqttCounts
from scheduler.errors import BbvError, MqttError
from scheduler.integrations.discovery import discovery_documents, our_configs
from scheduler.integrations.mqtt_topics import (
    Action,
    Commands,
    Topics,
    Trigger,
    camera_states,
    encode,
    error_document,
    parse_message,
    pause_document,
    perform,
    topic_matches,
    trigger_events,
)
from scheduler.tour.model import Mqtt, Site

if TYPE_CHECKING:
    from paho.mqtt.client import ConnectFlags, DisconnectFlags, MQTTMessage

log = logging.getLogger(__name__)

POLL_S = 0.5
#: least time between two status reads, however many commands ask for one
MIN_POLL_S = 0.1
RECONNECT_MIN_S, RECONNECT_MAX_S = 1, 30
#: commands and events waiting for the worker; past it a message is refused, not queued
QUEUE_MAX = 10_000
STOP_WAIT_S = 2.0
#: alarm triggers come with their retained message: the panel's state (see above)
TRIGGER_OPTIONS = SubscribeOptions(qos=1, noLocal=True, retainHandling=0)


class BridgeTarget(Commands, Protocol):
    """What the bridge asks of the engine: the control API's interface and the site.

    An engine that has ``mqtt_triggers()`` (alarms) and ``event()`` gets its trigger
    topics subscribed; one without them is bridged all the same.
    """

    def status(self) -> dict[str, Any]: ...

    @property
    def site(self) -> Site: ...


@dataclass(frozen=True)
class Credentials:
    username: str | None
    password: str | None = field(repr=False)  # never in a log line


def credentials(config: Mqtt, env: Mapping[str, str]) -> Credentials:
    """The user name and password from the variables the site names."""
    values: dict[str, str | None] = {}
    for key, name in (
        ("username_env", config.username_env),
        ("password_env", config.password_env),
    ):
        if name is None:
            values[key] = None
            continue
        value = env.get(name)
        if value is None:
            raise MqttError(
                f"mqtt: {key} names {name}, which is not set in the environment: "
                f"export {name}=... before bbv run"
            )
        values[key] = value
    return Credentials(values["username_env"], values["password_env"])


def _check_files(config: Mqtt) -> None:
    tls = config.tls
    if tls is None:
        return
    for key in ("ca_file", "cert_file", "key_file"):
        path = getattr(tls, key)
        if path is not None and not Path(path).is_file():
            raise MqttError(f"mqtt: tls.{key} {path} is not a readable file")


def no_delay(_client: paho.Client, _userdata: Any, sock: Any) -> None:
    """TCP_NODELAY on the broker connection (paho leaves Nagle's algorithm on).

    Nagle's algorithm holds a small message sent while the last is unacknowledged until
    the peer's delayed ACK, up to 40 ms on Linux; states and errors are small and go
    in bursts. The broker's side of the connection matters as much for commands: with
    Mosquitto's default (``set_tcp_nodelay false``) a published goto reached the wire
    in 51 ms at p99 on a loaded bus, 9-14 ms with it on (bench/mqtt.py, docs/mqtt.md).
    """
    setsockopt = getattr(sock, "setsockopt", None)  # a websocket wrapper has none
    if setsockopt is not None:
        with contextlib.suppress(OSError):
            setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


class MqttBridge:
    """One site's bridge between its engine and a broker (see the module docstring)."""

    def __init__(
        self,
        config: Mqtt,
        target: BridgeTarget,
        *,
        env: Mapping[str, str] | None = None,
        clock: Clock | None = None,
        poll_s: float = POLL_S,
        reconnect_s: tuple[int, int] = (RECONNECT_MIN_S, RECONNECT_MAX_S),
        client_id: str | None = None,
        site: Site | None = None,
    ) -> None:
        # Checked here, before the engine drives anything: a missing variable is a
        # one-line error at start, not a bridge that never connects.
        self._credentials = credentials(config, os.environ if env is None else env)
        _check_files(config)
        self.config, self._target = config, target
        self._clock = clock or SystemClock()
        self._poll_s, self._reconnect_s = poll_s, reconnect_s
        site = site or target.site  # before the engine starts, the caller has the site
        self.topics = Topics(config.prefix_for(site.name))
        # Unique per process: a broker drops the older of two connections with one id.
        self._client_id = client_id or f"bbv-{site.name}-{socket.gethostname()}-{os.getpid()}"
        self.counts = MqttCounts()
        self._site = site
        self._docs: dict[str, bytes] = self._discovery(site)
        self._triggers: list[Trigger] = self._read_triggers()
        self._subscribed_triggers: set[str] = set()
        #: the payload last taken on each trigger topic (a retained one equal to it is a
        #: redelivery); read and written on paho's thread only
        self._levels: dict[str, str] = {}
        self._published: dict[str, bytes] = {}
        self._states: set[str] = set()  # state topics published for cameras of the site
        self._generation: object = None
        self._fresh = threading.Event()  # a (re)connect: publish everything again
        self._kick = threading.Event()
        self._halt = threading.Event()
        self._lock = threading.Lock()  # the publisher's own state against on_connect
        self._queue: queue.Queue[tuple[str, str, Action] | None] = queue.Queue(QUEUE_MAX)
        self._client: paho.Client | None = None
        self._threads: list[threading.Thread] = []
        #: notified at every connect and disconnect (tests and benches wait on it)
        self.changed = threading.Condition()
        self.since: str | None = None  # when the connection was last made or lost
        self.last_error: str | None = None

    # --- life cycle ---------------------------------------------------------------------

    def start(self) -> None:
        """Connect in the background and go: the engine never waits for the broker."""
        client = paho.Client(
            CallbackAPIVersion.VERSION2, client_id=self._client_id, protocol=paho.MQTTv5
        )
        client.on_connect = self._on_connect
        client.on_disconnect = self._on_disconnect
        client.on_connect_fail = self._on_connect_fail
        client.on_message = self._on_message
        client.on_socket_open = no_delay
        client.will_set(self.topics.availability, "offline", qos=1, retain=True)
        creds = self._credentials
        if creds.username is not None:
            client.username_pw_set(creds.username, creds.password)
        if self.config.secure:
            self._tls(client)
        client.reconnect_delay_set(*self._reconnect_s)
        self.since = self._clock.now().isoformat(timespec="seconds")
        client.connect_async(
            self.config.host,
            self.config.port,
            keepalive=int(self.config.keepalive.total_seconds()),
            clean_start=True,
        )
        self._client = client
        client.loop_start()
        for name, run in (("mqtt-publisher", self._publisher), ("mqtt-worker", self._worker)):
            thread = threading.Thread(target=run, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        log.info("mqtt: bridging %s on %s", self.topics.prefix, self.config.broker)

    def _tls(self, client: paho.Client) -> None:
        tls = self.config.tls
        verify = tls is None or tls.verify
        try:
            client.tls_set(
                ca_certs=tls.ca_file if tls else None,
                certfile=tls.cert_file if tls else None,
                keyfile=tls.key_file if tls else None,
                cert_reqs=ssl.CERT_REQUIRED if verify else ssl.CERT_NONE,
            )
        except (OSError, ssl.SSLError, ValueError) as err:
            raise MqttError(f"mqtt: TLS set-up failed: {err}") from err
        if not verify:
            client.tls_insecure_set(True)

    def stop(self) -> None:
        """Say ``offline``, disconnect cleanly (no last will), stop the threads."""
        self._halt.set()
        self._kick.set()
        self._queue.put(None)
        for thread in self._threads:
            thread.join(timeout=5)
        self._threads.clear()
        client = self._client
        if client is None:
            return
        if self.counts.connected:
            info = client.publish(self.topics.availability, "offline", qos=1, retain=True)
            self.counts.sent += 1
            # The connection may go meanwhile (RuntimeError): the broker sends the last will.
            with contextlib.suppress(RuntimeError, ValueError):
                info.wait_for_publish(STOP_WAIT_S)
        client.disconnect()
        client.loop_stop()
        self.counts.connected = False
        self._client = None
        log.info("mqtt: disconnected from %s", self.config.broker)

    @property
    def connected(self) -> bool:
        return self.counts.connected

    def wait_connected(self, connected: bool = True, timeout: float | None = None) -> bool:
        """Wait until the bridge is (or is not) connected; whether it came to that."""
        with self.changed:
            return self.changed.wait_for(lambda: self.counts.connected is connected, timeout)

    def _notify(self) -> None:
        with self.changed:
            self.changed.notify_all()

    def link(self) -> dict[str, Any]:
        """The bridge's entry in the status's ``links`` (read under the engine's lock)."""
        return {
            "state": "connected" if self.counts.connected else "disconnected",
            "broker": self.config.broker,
            "prefix": self.topics.prefix,
            "since": self.since,
            "error": self.last_error,
        }

    def fault(self) -> str | None:
        """One line for ``bbv status`` while the bridge is not connected; None when it is."""
        if self.counts.connected or self._client is None:
            return None
        why = f": {self.last_error}" if self.last_error else ""
        return f"mqtt: not connected to {self.config.broker} since {self.since}{why} (retrying)"

    # --- paho's thread ------------------------------------------------------------------

    def _on_connect(
        self,
        client: paho.Client,
        _userdata: Any,
        _flags: ConnectFlags,
        reason: ReasonCode,
        _properties: Properties | None,
    ) -> None:
        if reason.is_failure:
            self.last_error = str(reason)
            log.warning("mqtt: %s refused the connection: %s", self.config.broker, reason)
            self._notify()
            return
        self.counts.connected = True
        self.counts.connects += 1
        self.last_error = None
        self.since = self._clock.now().isoformat(timespec="seconds")
        fresh = SubscribeOptions(qos=1, noLocal=True, retainHandling=2)
        # The sweeps take the retained configs and states a former run left, to remove
        # those of cameras no longer on the site.
        sweep = SubscribeOptions(qos=1, noLocal=True, retainHandling=0)
        with self._lock:
            wanted = [(t, fresh) for t in self.topics.subscriptions()]
            wanted.append((f"{self.topics.prefix}/camera/+/state", sweep))
            if self.config.discovery:
                wanted.append((our_configs(self.config.discovery_prefix, self.topics), sweep))
            triggers = {t.topic for t in self._triggers}
            wanted += [(t, TRIGGER_OPTIONS) for t in sorted(triggers)]
            self._subscribed_triggers = triggers
        client.subscribe(wanted)
        log.info("mqtt: connected to %s", self.config.broker)
        self._fresh.set()
        self._kick.set()
        self._notify()

    def _on_connect_fail(self, _client: paho.Client, _userdata: Any) -> None:
        self.last_error = "no answer from the broker"
        self._notify()

    def _on_disconnect(
        self,
        _client: paho.Client,
        _userdata: Any,
        _flags: DisconnectFlags,
        reason: ReasonCode,
        _properties: Properties | None,
    ) -> None:
        was = self.counts.connected
        self.counts.connected = False
        self.since = self._clock.now().isoformat(timespec="seconds")
        if reason.is_failure:
            self.last_error = str(reason)
        if was and not self._halt.is_set():
            log.warning(
                "mqtt: lost %s (%s): reconnecting, the engine drives on", self.config.broker, reason
            )
        self._notify()

    def _on_message(self, _client: paho.Client, _userdata: Any, msg: MQTTMessage) -> None:
        self.counts.received += 1
        try:
            self._route(msg.topic, bytes(msg.payload), bool(msg.retain))
        except Exception:  # a message must never take the network loop down
            log.exception("mqtt: message on %s failed", msg.topic)

    def _route(self, topic: str, raw: bytes, retained: bool) -> None:
        if self._sweep(topic, raw, retained):
            return
        try:
            payload = raw.decode("utf-8")
        except UnicodeDecodeError:
            self._refuse(topic, repr(raw[:40]), "payload is not UTF-8 text")
            return
        events = trigger_events(self._triggers, topic, payload)
        if events:
            level = payload.strip()
            if retained:
                events = trigger_events(self._triggers, topic, payload, levels_only=True)
                if not events or self._levels.get(topic) == level:
                    log.info(
                        "mqtt: retained %r on %s ignored: %s",
                        payload,
                        topic,
                        "the state already taken" if events else "a moment, not a state",
                    )
                    return
                log.info("mqtt: retained %r on %s taken as the alarm's state", payload, topic)
            self._levels[topic] = level
            for event in events:
                self._enqueue(topic, payload, event)
            return
        if any(topic_matches(t.topic, topic) for t in self._triggers):
            log.debug("mqtt: %r on %s is neither ON nor OFF of its trigger", payload, topic)
            return
        try:
            action = parse_message(self.topics, self._site, topic, payload)
        except BbvError as err:
            self._refuse(topic, payload, err)
            return
        if action is None:
            return
        if retained:
            # A command someone published retained would run at every reconnect.
            log.info("mqtt: retained command on %s ignored: no stale command is replayed", topic)
            return
        self._enqueue(topic, payload, action)

    def _sweep(self, topic: str, raw: bytes, retained: bool) -> bool:
        """A retained config or state of ours a former run left: removed if stale."""
        prefix = self.config.discovery_prefix
        ours = self.config.discovery and topic_matches(our_configs(prefix, self.topics), topic)
        state = topic_matches(f"{self.topics.prefix}/camera/+/state", topic)
        if not (ours or state):
            return False
        if retained and raw:
            current = (
                self._docs if ours else {self.topics.state(n): b"" for n in self._site.cameras}
            )
            if topic not in current:
                log.info("mqtt: removing %s, left by a camera no longer on the site", topic)
                self._publish(topic, b"", retain=True)
        return True

    def _enqueue(self, topic: str, payload: str, action: Action) -> None:
        try:
            self._queue.put_nowait((topic, payload, action))
        except queue.Full:
            self._refuse(topic, payload, f"{QUEUE_MAX} commands are waiting: this one is refused")

    def _refuse(self, topic: str, payload: str, err: BbvError | str) -> None:
        self.counts.commands_refused += 1
        log.warning("mqtt: %s %r refused: %s", topic, payload, err)
        self._publish(self.topics.error, encode(error_document(topic, payload, err)))

    # --- the worker ---------------------------------------------------------------------

    def _worker(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            topic, payload, action = item
            try:
                perform(action, self._target, actor=f"mqtt {topic}")
            except BbvError as err:
                self._refuse(topic, payload, err)
            except Exception as err:
                log.exception("mqtt: %s %r failed", topic, payload)
                self._refuse(topic, payload, f"internal error: {type(err).__name__}: {err}")
            self._kick.set()

    # --- the publisher ------------------------------------------------------------------

    def _publisher(self) -> None:
        while not self._halt.is_set():
            try:
                self._publish_round()
            except Exception:
                log.exception("mqtt: publishing the state failed")
            self._clock.wait(self._halt, MIN_POLL_S)
            self._clock.wait(self._kick, self._poll_s)
            self._kick.clear()

    def _publish_round(self) -> None:
        if self._halt.is_set():
            return
        status = self._target.status()
        generation = status.get("engine", {}).get("generation")
        if generation != self._generation:
            self._generation = generation
            self._site_changed()
        if not self.counts.connected:
            return
        if self._fresh.is_set():
            self._fresh.clear()
            with self._lock:
                self._published.clear()
            self._publish(self.topics.availability, b"online", retain=True)
            if self.config.discovery:
                for topic, payload in self._docs.items():
                    self._publish(topic, payload, retain=True)
        states = camera_states(status)
        for name, document in states.items():
            self._changed(self.topics.state(name), encode(document))
        self._changed(self.topics.pause_state, encode(pause_document(status)))
        with self._lock:
            gone = self._states - {self.topics.state(n) for n in states}
            self._states = {self.topics.state(n) for n in states}
        for topic in sorted(gone):
            self._publish(topic, b"", retain=True)

    def _changed(self, topic: str, payload: bytes) -> None:
        with self._lock:
            if self._published.get(topic) == payload:
                return
            self._published[topic] = payload
        self._publish(topic, payload, retain=True)

    def _publish(self, topic: str, payload: bytes, *, retain: bool = False) -> None:
        client = self._client
        if client is None or not self.counts.connected:
            return
        client.publish(topic, payload, qos=1 if retain else 0, retain=retain)
        self.counts.sent += 1

    def _discovery(self, site: Site) -> dict[str, bytes]:
        if not self.config.discovery:
            return {}
        docs = discovery_documents(
            site, self.topics, self.config.discovery_prefix, self.config.button_pulse
        )
        return {topic: encode(doc) for topic, doc in docs.items()}

    def _read_triggers(self) -> list[Trigger]:
        read: Callable[[], Sequence[Trigger]] | None = getattr(self._target, "mqtt_triggers", None)
        if read is None:
            return []
        try:
            return list(read())
        except BbvError as err:
            log.error("mqtt: the alarm triggers could not be read: %s", err)
            return []

    def _site_changed(self) -> None:
        """A reload: the configs of cameras gone removed, the new ones and the new
        triggers taken (the first status read only records the generation)."""
        site = self._target.site
        docs = self._discovery(site)
        triggers = self._read_triggers()
        with self._lock:
            old_docs, self._docs, self._site = self._docs, docs, site
            self._triggers = triggers
            old_triggers = self._subscribed_triggers
            new_triggers = {t.topic for t in triggers}
            self._subscribed_triggers = new_triggers
        for topic in sorted(old_docs.keys() - docs.keys()):
            self._publish(topic, b"", retain=True)
        if docs != old_docs:
            for topic in sorted(docs.keys()):
                if old_docs.get(topic) != docs[topic]:
                    self._publish(topic, docs[topic], retain=True)
        client = self._client
        if client is None or not self.counts.connected:
            return
        added, removed = sorted(new_triggers - old_triggers), sorted(old_triggers - new_triggers)
        if removed:
            client.unsubscribe(removed)
        if added:
            client.subscribe([(t, TRIGGER_OPTIONS) for t in added])
