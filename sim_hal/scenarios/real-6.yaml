# The N = 6 real-robot arena (§4.2, Table 2, Fig. 6) in simulation: 2.8 x 2.8 m,
# cue of radius 0.45 m at the centre, 30 deg odometry noise.
dt: 0.512
duration: 7200
robots: 6
arena: {width: 2.8, height: 2.8}
cue: {x: 1.4, y: 1.4, radius: 0.45}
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
      angles_deg: [60, 90, 120]
