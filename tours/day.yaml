# By day: the gate and car park in random order, and a patrol/autopan sweep of the
# pontoons, quay and workshop using the receivers' own patrols.
tours:
  day-watch:
    description: gate and car park, in random order, Monday to Saturday
    cameras: [gate, car-park]
    schedule: {window: {from: dawn, to: dusk}, days: mon-sat}
    priority: 10
    random: true
    dwell: 20s
    steps:
      - goto: 7
      - goto: 8
      - goto: 9
        dwell: 30s
      - move: [right, out]
        pan_speed: 0x10
        tilt_speed: 0x00
        zoom_speed: 2
        for: 3s

  pontoon-sweep:
    description: native patrol and autopan over the water
    cameras: [quay, pontoon, workshop]
    schedule: {window: {from: dawn, to: dusk}}
    priority: 10
    stagger: 10s
    steps:
      - patrol: 1
        for: 5m
      - autopan: 3m
      - goto: 10
        dwell: 30s
      - patrol: 2
        for: 4m
