# An example fleet inventory (docs/inventory.md) for deploy/fleet and kobot-fleet.
# In the order the README's "Deploying to robots" goes: install the robots' OS packages, then
# calibrate each robot (kobot-calibrate ir prints its hal.kobot.floor block; the encoder's ticks per
# wheel revolution come from its datasheet and gearbox), put those values below, then:
#   deploy/fleet --inventory FLEET.yaml deploy --key-file fleet.key --dry-run
# A robot whose config is incomplete or misspelled is named in the plan and the dry run exits 1.
defaults:
  ssh_user: pi
  ssh_options:
    - IdentityFile=~/.ssh/kobot_fleet
    - IdentitiesOnly=yes
  # link_port: 47800 (the default) is the UDP port kobot-fleet talks to
  config:
    # robots wait IDLE after a deploy until `kobot-fleet ... start`
    agent.autostart: false
    controller.method: rla
    # the real robot (also the default: deploy/fleet never leaves a robot on the simulator)
    hal.backend: kobot
    # the Pi's UART, as the README's step 2 sets it up (or a /dev/serial/by-id/... USB path)
    hal.kobot.serial.port: /dev/serial0
    # encoder ticks per wheel revolution: the same for robots with the same motors
    hal.kobot.odometry.ticks_per_rev: 1440
    # intrinsics from `kobot-calibrate camera`, copied to the robot (without it: a nominal pinhole)
    # hal.kobot.camera.calibration: /etc/kobot-agent/intrinsics.yaml

robots:
  - id: kobot-01
    host: 192.168.1.21
    config:
      # this robot's own floor IR calibration: `kobot-calibrate ir` on it prints these two lines
      hal.kobot.floor.floor: [61.0, 74.0, 52.0, 68.0]
      hal.kobot.floor.bright: [931.0, 902.0, 957.0, 944.0]
  - id: kobot-02
    host: kobot-02.local
    config:
      controller.method: lba
      hal.kobot.floor.floor: [58.0, 70.0, 55.0, 63.0]
      hal.kobot.floor.bright: [918.0, 897.0, 940.0, 925.0]
  - id: kobot-03
    host: 192.168.1.23
    ssh_port: 2222
    config:
      hal.kobot.floor.floor: [64.0, 71.0, 50.0, 66.0]
      hal.kobot.floor.bright: [925.0, 910.0, 949.0, 938.0]
