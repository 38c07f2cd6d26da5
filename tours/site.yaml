# Harbour Yard: a marina on Southampton Water, five PTZ cameras on one RS422 line.
# Times are in the site's zone; dusk and dawn come from the location below.
site:
  name: harbour-yard
  timezone: Europe/London
  location: {latitude: 50.8965, longitude: -1.3925}
  defaults:
    resume_after: 2m        # manual control lapses after 2 minutes without a command
    transit: 3s             # time a preset move takes, unless a camera says otherwise
    relay_limits: {wash: 10s, wiper: 1m, lights: 18h, floodlight: 6h}
  buses:
    main:
      port: sim://main      # a real site: /dev/ttyUSB0, or socket://10.0.0.20:4001
      baud: 9600
      format: 8N1
      address_gap: 80ms     # receivers want a breath between frames to one address
  cameras:
    gate:
      address: 1
      home: 1
      wash_preset: 20
      transit: 2s
      description: main gate and barrier
    quay:
      address: 2
      home: 1
      wash_preset: 20
      transit: 4s           # a long-range head on the quay wall: slow to slew
      description: visitor berths and fuel pontoon
    pontoon:
      address: 3
      home: 1
      wash_preset: 20
      description: pontoons A-D
    car-park:
      address: 4
      home: 1
      aux: [lights, wiper]  # no washer fitted on this one
      description: car park and boat hoist
    workshop:
      address: 5
      home: 1
      wash_preset: 20
      # Wired by the installer: the floodlight contactor is on output 4.
      aux: {wiper: 2, wash: 3, floodlight: 4}
      description: workshop yard and fuel store
