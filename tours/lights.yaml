# Lights: the yard lights from just after dusk to dawn; the workshop floodlight at
# fixed times on weekday evenings.
relays:
  yard-lights:
    cameras: [gate, car-park]
    aux: lights
    schedule: {window: {from: dusk+10m, to: dawn}}

  workshop-flood:
    cameras: [workshop]
    aux: floodlight
    schedule: {window: {from: "17:30", to: "22:00"}, days: mon-fri}
