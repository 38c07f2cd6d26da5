# Salt spray: every camera wipes once an hour; the ones with washers get a wash cycle
# at night, staggered so only one pump runs at a time.
jobs:
  wiper-sweep:
    description: one wipe an hour, a camera every 10 seconds
    cameras: all
    schedule: {cron: "0 * * * *"}
    stagger: 10s
    end: stay               # the head does not move, so there is nothing to go back to
    steps:
      - wiper: 6s

  nightly-wash:
    description: wash cycle at the wash preset, then back to the tour
    cameras: [gate, quay, pontoon, workshop]
    schedule: {cron: "20 3 * * *"}
    priority: 10
    stagger: 90s
    steps:
      - goto: wash
        dwell: 2s
      - wash: 8s
      - wiper: 6s
      - wait: 2s
