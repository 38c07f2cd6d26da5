"""Home Assistant discovery documents: a device per camera, the entities its outputs
call for, every one with the availability topic and a unique id."""

from __future__ import annotations

from datetime import timedelta
from typing import Any

from scheduler.integrations.discovery import discovery_documents, node_id, our_configs
from scheduler.integrations.mqtt_topics import Topics, topic_matches

from .mqttkit import site

T = Topics("bbv/mqtt-site")
DOCS = discovery_documents(site(), T, "homeassistant", timedelta(seconds=5))
NODE = "bbv_mqtt-site"


def entity(component: str, object_id: str) -> dict[str, Any]:
    return DOCS[f"homeassistant/{component}/{NODE}/{object_id}/config"]


def test_every_entity_of_each_camera() -> None:
    assert node_id(T) == NODE
    got = sorted(topic.split("/", 1)[1].rsplit("/", 1)[0] for topic in DOCS)
    assert got == sorted(
        f"{component}/{NODE}/{object_id}"
        for component, object_id in [
            ("switch", "pause"),
            # gate: the spec's three outputs
            ("select", "gate_preset"),
            ("switch", "gate_aux_lights"),
            ("button", "gate_wash"),
            ("button", "gate_wiper"),
            ("sensor", "gate_owner"),
            ("sensor", "gate_tour"),
            ("sensor", "gate_step"),
            ("binary_sensor", "gate_bus_fault"),
            # yard: a wiper and a floodlight, no washer, no lights
            ("select", "yard_preset"),
            ("switch", "yard_aux_floodlight"),
            ("button", "yard_wiper"),
            ("sensor", "yard_owner"),
            ("sensor", "yard_tour"),
            ("sensor", "yard_step"),
            ("binary_sensor", "yard_bus_fault"),
        ]
    )


def test_each_camera_is_a_bbv_receiver_device_and_every_entity_is_available_by_topic() -> None:
    ids = [doc["unique_id"] for doc in DOCS.values()]
    assert len(set(ids)) == len(ids), "unique ids"
    for doc in DOCS.values():
        assert doc["availability_topic"] == "bbv/mqtt-site/availability"
        assert (doc["payload_available"], doc["payload_not_available"]) == ("online", "offline")
        assert doc["device"]["manufacturer"] == "BBV"
    gate = entity("select", "gate_preset")["device"]
    assert gate == {
        "identifiers": [f"{NODE}_gate"],
        "name": "gate",
        "manufacturer": "BBV",
        "model": "receiver",
        "via_device": NODE,
    }
    assert entity("sensor", "yard_owner")["device"]["identifiers"] == [f"{NODE}_yard"]


def test_the_preset_select_goes_through_the_goto_topic() -> None:
    select = entity("select", "gate_preset")
    assert select["command_topic"] == "bbv/mqtt-site/camera/gate/goto"
    assert select["options"][:4] == ["home", "wash", "1", "2"] and select["options"][-1] == "32"
    assert entity("select", "yard_preset")["options"][:2] == ["home", "1"], "yard: no wash preset"


def test_buttons_pulse_their_output_within_its_limit_and_switches_follow_the_relays() -> None:
    assert entity("button", "gate_wash")["payload_press"] == "ON 5s"
    short = discovery_documents(site(), T, "homeassistant", timedelta(seconds=30))
    wash = short[f"homeassistant/button/{NODE}/gate_wash/config"]
    assert wash["payload_press"] == "ON 10s", "capped at the site's wash limit"
    light = entity("switch", "gate_aux_lights")
    assert light["command_topic"] == "bbv/mqtt-site/camera/gate/aux/lights/set"
    assert light["state_topic"] == "bbv/mqtt-site/camera/gate/state"
    assert "'lights' in value_json.relays" in light["value_template"]
    fault = entity("binary_sensor", "yard_bus_fault")
    assert fault["device_class"] == "problem"
    assert entity("switch", "pause")["command_topic"] == "bbv/mqtt-site/pause/set"


def test_the_sweep_filter_takes_every_config_of_this_bridge_and_no_other() -> None:
    sweep = our_configs("homeassistant", T)
    assert all(topic_matches(sweep, topic) for topic in DOCS)
    other = discovery_documents(site(), Topics("bbv/elsewhere"), "homeassistant", timedelta(1))
    assert not any(topic_matches(sweep, topic) for topic in other)
