# After dark the three waterside cameras walk the perimeter, a few seconds apart so
# that they do not all slew at once.
tours:
  night-perimeter:
    description: perimeter walk from dusk to dawn
    cameras: [gate, quay, pontoon]
    schedule: {window: {from: dusk, to: dawn}}
    priority: 10
    stagger: 5s
    jitter: 2s              # dwell varies by up to 2 s, so the walk is not predictable
    steps:
      - goto: 2
        dwell: 12s
      - goto: 3
        dwell: 12s
      - goto: 4
        dwell: 15s
      - move: left
        speed: 0x18
        for: 4s
      - goto: 5
        dwell: 12s
      - goto: 6
        dwell: 20s
        transit: 5s         # the far end of the quay
