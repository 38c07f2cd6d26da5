# Alarms: presets on events. The gate PIR (on the intruder panel's MQTT bridge)
# swings the gate and car-park cameras to the barrier while it sees someone, and for
# at most 5 minutes; the fuel store's door contact, posted to the engine's own API
# (POST /events/fuel-door, or bbv event fuel-door), turns the quay and workshop
# cameras to the fuel pontoon and store for 2 minutes, above manual control.
alarms:
  gate-pir:
    on: {mqtt: harbour-yard/alarms/gate-pir, payload: "ON", off: "OFF"}
    cameras: [gate, car-park]
    goto: {gate: 4, car-park: 6}
    while: active
    hold: 5m
    retrigger: extend

  fuel-door:
    on: {event: fuel-door}
    cameras: [quay, workshop]
    goto: 7
    hold: 2m
    retrigger: restart
    rank: above-manual
