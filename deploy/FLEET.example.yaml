# An example fleet inventory (docs/inventory.md) for deploy/fleet and kobot-fleet.
# Copy it to FLEET.yaml, put in your robots' addresses, then:
#   deploy/fleet --inventory FLEET.yaml deploy --key-file fleet.key --dry-run
defaults:
  ssh_user: pi
  ssh_options:
    - IdentityFile=~/.ssh/kobot_fleet
    - IdentitiesOnly=yes
  link_port: 47800
  config:
    # robots wait IDLE after a deploy until `kobot-fleet ... start`
    agent.autostart: false
    controller.method: rla
    hal.backend: kobot

robots:
  - id: kobot-01
    host: 192.168.1.21
  - id: kobot-02
    host: kobot-02.local
    config:
      controller.method: lba
  - id: kobot-03
    host: 192.168.1.23
    ssh_port: 2222
