"""The site's ``mqtt`` section: what it takes, and each refusal with file:line:column."""

from __future__ import annotations

import pytest

from scheduler.errors import ValidationError
from scheduler.tour.loader import load_texts
from scheduler.tour.model import Mqtt

SITE = """\
site:
  name: harbour-yard
  timezone: UTC
  location: {latitude: 51.5, longitude: 0.0}
  buses:
    main: {port: sim://mqtt-config}
  cameras:
    gate: {address: 1, home: 1}
"""


def mqtt_of(section: str) -> Mqtt:
    site = load_texts({"site.yaml": SITE + section}).site
    assert site.mqtt is not None
    return site.mqtt


def test_no_section_no_bridge() -> None:
    assert load_texts({"site.yaml": SITE}).site.mqtt is None


def test_the_defaults() -> None:
    mqtt = mqtt_of('  mqtt: {broker: "mqtt://10.0.0.2"}\n')
    assert (mqtt.host, mqtt.port, mqtt.secure) == ("10.0.0.2", 1883, False)
    assert mqtt.prefix_for("harbour-yard") == "bbv/harbour-yard"
    assert (mqtt.discovery, mqtt.discovery_prefix, mqtt.keepalive.total_seconds()) == (
        True,
        "homeassistant",
        30.0,
    )
    secure = mqtt_of("  mqtt: {broker: mqtts://broker.lan, tls: {verify: false}}\n")
    assert (secure.port, secure.secure, secure.tls and secure.tls.verify) == (8883, True, False)
    named = mqtt_of("  mqtt: {broker: mqtt://b:1884, topic_prefix: site/cams, username_env: U}\n")
    assert (named.port, named.prefix_for("x"), named.username_env) == (1884, "site/cams", "U")


REFUSED = [
    ('{broker: "http://b"}', "site.yaml:9:18: site.mqtt.broker: broker must be mqtt://", "scheme"),
    ("{broker: mqtt://u:p@b}", "site.mqtt.broker: broker must be", "credentials in the URL"),
    ("{broker: mqtt://b:0}", "broker port must be 1-65535", "port 0"),
    ("{broker: mqtt://b:70000}", "broker port must be 1-65535", "port too high"),
    ("{broker: mqtt://b, topic_prefix: a/+/b}", "site.yaml:9:42: site.mqtt.topic_prefix", "+"),
    ("{broker: mqtt://b, topic_prefix: /a}", "no +, #, leading", "leading /"),
    ("{broker: mqtt://b, keepalive: 1s}", "keepalive must be 5s to 30m, got 1s", "keepalive"),
    ("{broker: mqtt://b, keepalive: 10}", "site.mqtt.keepalive", "a bare number"),
    ("{broker: mqtt://b, password_env: P}", "password_env needs username_env", "no user"),
    ("{broker: mqtt://b, username_env: 1x}", "environment variable name", "a bad name"),
    ("{broker: mqtt://b, tls: {}}", "tls options need an mqtts:// broker", "TLS on mqtt://"),
    ("{broker: mqtts://b, tls: {key_file: k}}", "tls.key_file needs tls.cert_file", "key alone"),
    ("{broker: mqtt://b, password: x}", "site.mqtt.password", "an unknown key: no secrets"),
    ("{topic_prefix: a}", "site.mqtt: missing 'broker'", "no broker"),
]


@pytest.mark.parametrize(("section", "says", "why"), REFUSED, ids=[r[2] for r in REFUSED])
def test_a_bad_section_is_refused_with_its_place(section: str, says: str, why: str) -> None:
    with pytest.raises(ValidationError) as err:
        load_texts({"site.yaml": SITE + f"  mqtt: {section}\n"})
    assert says in str(err.value), why
    assert str(err.value).startswith("site.yaml:9:"), str(err.value)
