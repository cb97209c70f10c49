# The N = 4 real-robot arena (§4.2, Table 2) in simulation: 2.8 x 1.4 m, cue of
# radius 0.3 m at the centre, 30 deg odometry noise standing in for the real robots'.
dt: 0.512
duration: 7200
robots: 4
arena: {width: 2.8, height: 1.4}
cue: {x: 1.4, y: 0.7, radius: 0.3}
landmarks: {per_wall: 3}
noise: {model: paper, sigma_deg: 30}
controller:
  beeclust: {w_max: 90, c: 5000}
  lba: {tau_e: 3}
  rla:
    schedule: cyclical
    amp: 1.0
    period: 100
    actions:
      lengths: [1.0, 1.4]
      angles_deg: [36, 90, 144]
