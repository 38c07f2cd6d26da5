"""PURE: Home Assistant MQTT discovery documents for a site's cameras.

Home Assistant reads a retained config per entity at
``<discovery_prefix>/<component>/<node_id>/<object_id>/config`` and builds the entity
and its device from it (https://www.home-assistant.io/integrations/mqtt/#mqtt-discovery);
an empty retained payload on that topic removes the entity. Per camera, one device
(identifiers, name, manufacturer BBV, model receiver) with:

- ``select`` preset: home and wash where the camera has them, then 1-32; choosing one
  publishes it on the camera's goto topic;
- ``button`` wash / wiper (where the camera has the output): the output ON for the
  site's ``button_pulse``, at most the output's relay limit;
- ``switch`` per other output (lights, floodlight...): ``aux/<output>/set`` ON/OFF,
  its state from the camera's ``relays``;
- ``sensor`` owner, tour, step, with the whole state as attributes;
- ``binary_sensor`` bus fault (device class problem).

And one device for the engine itself with a ``switch`` pause (every camera). Every
entity names the bridge's availability topic, so a dead engine shows unavailable.
``node_id`` is the topic prefix made safe (``bbv/harbour-yard`` -> ``bbv_harbour-yard``),
so two bridges with different prefixes never share an entity.
"""

from __future__ import annotations

import re
from datetime import timedelta
from typing import Any

from scheduler.integrations.mqtt_topics import Topics
from scheduler.protocol.commands import PRESET_MAX, PRESET_MIN
from scheduler.tour.model import Camera, Site

MANUFACTURER = "BBV"
MODEL = "receiver"
#: outputs that are pulsed (a button), not held (a switch)
PULSED = ("wash", "wiper")

_UNSAFE = re.compile(r"[^A-Za-z0-9_-]")


def safe_id(text: str) -> str:
    """``text`` with every character Home Assistant refuses in an id made ``_``."""
    return _UNSAFE.sub("_", text)


def node_id(topics: Topics) -> str:
    return safe_id(topics.prefix)


def config_topic(discovery_prefix: str, component: str, node: str, object_id: str) -> str:
    return f"{discovery_prefix}/{component}/{node}/{object_id}/config"


def our_configs(discovery_prefix: str, topics: Topics) -> str:
    """The filter that takes every config this bridge may have published."""
    return f"{discovery_prefix}/+/{node_id(topics)}/+/config"


def _availability(topics: Topics) -> dict[str, Any]:
    return {
        "availability_topic": topics.availability,
        "payload_available": "online",
        "payload_not_available": "offline",
    }


def _pulse_payload(site: Site, output: str, pulse: timedelta) -> str:
    limit = site.relay_limit(output)
    seconds = min(pulse, limit).total_seconds()
    return f"ON {seconds:g}s"


def _camera_entities(
    site: Site, name: str, cam: Camera, topics: Topics
) -> list[tuple[str, str, dict[str, Any]]]:
    """(component, what, config without the common keys) of one camera."""
    state = topics.state(name)
    presets = [p for p, n in (("home", cam.home), ("wash", cam.wash_preset)) if n is not None]
    presets += [str(n) for n in range(PRESET_MIN, PRESET_MAX + 1)]
    out: list[tuple[str, str, dict[str, Any]]] = [
        (
            "select",
            "preset",
            {"name": "Preset", "command_topic": topics.goto(name), "options": presets},
        )
    ]
    for output in sorted(cam.aux, key=lambda o: cam.aux[o]):
        if output in PULSED:
            continue
        out.append(
            (
                "switch",
                f"aux_{output}",
                {
                    "name": output.capitalize(),
                    "command_topic": topics.aux_set(name, output),
                    "payload_on": "ON",
                    "payload_off": "OFF",
                    "state_topic": state,
                    "value_template": (
                        f"{{{{ 'ON' if '{output}' in value_json.relays else 'OFF' }}}}"
                    ),
                    "state_on": "ON",
                    "state_off": "OFF",
                },
            )
        )
    for sensor, template in (
        ("owner", "{{ value_json.owner or 'idle' }}"),
        ("tour", "{{ value_json.tour or 'none' }}"),
        ("step", "{{ value_json.step_text or '' }}"),
    ):
        out.append(
            (
                "sensor",
                sensor,
                {
                    "name": sensor.capitalize(),
                    "state_topic": state,
                    "value_template": template,
                    "json_attributes_topic": state,
                },
            )
        )
    out.append(
        (
            "binary_sensor",
            "bus_fault",
            {
                "name": "Bus fault",
                "device_class": "problem",
                "state_topic": state,
                "value_template": "{{ 'ON' if value_json.bus_fault else 'OFF' }}",
                "payload_on": "ON",
                "payload_off": "OFF",
            },
        )
    )
    return out


def _buttons(
    site: Site, name: str, cam: Camera, topics: Topics, pulse: timedelta
) -> list[tuple[str, str, dict[str, Any]]]:
    return [
        (
            "button",
            output,
            {
                "name": output.capitalize(),
                "command_topic": topics.aux_set(name, output),
                "payload_press": _pulse_payload(site, output, pulse),
            },
        )
        for output in PULSED
        if output in cam.aux
    ]


def discovery_documents(
    site: Site, topics: Topics, discovery_prefix: str, pulse: timedelta
) -> dict[str, dict[str, Any]]:
    """Config topic -> config document, for every entity of the site."""
    node = node_id(topics)
    engine_device = {
        "identifiers": [node],
        "name": f"bbv {site.name}",
        "manufacturer": MANUFACTURER,
        "model": "engine",
    }
    docs: dict[str, dict[str, Any]] = {}
    pause = {
        "name": "Pause",
        "unique_id": f"{node}_pause",
        "command_topic": topics.pause_set,
        "payload_on": "ON",
        "payload_off": "OFF",
        "state_topic": topics.pause_state,
        "value_template": "{{ 'ON' if value_json.paused else 'OFF' }}",
        "state_on": "ON",
        "state_off": "OFF",
        "device": engine_device,
        **_availability(topics),
    }
    docs[config_topic(discovery_prefix, "switch", node, "pause")] = pause
    for name, cam in site.cameras.items():
        device = {
            "identifiers": [f"{node}_{safe_id(name)}"],
            "name": name,
            "manufacturer": MANUFACTURER,
            "model": MODEL,
            "via_device": node,
        }
        entities = _camera_entities(site, name, cam, topics)
        entities += _buttons(site, name, cam, topics, pulse)
        for component, what, config in entities:
            object_id = safe_id(f"{name}_{what}")
            docs[config_topic(discovery_prefix, component, node, object_id)] = {
                **config,
                "unique_id": f"{node}_{object_id}",
                "device": device,
                **_availability(topics),
            }
    return docs
