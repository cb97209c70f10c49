# The N = 4 real-robot arena (§4.2, Table 2) in simulation, with the real Kobot's physics where
# the paper or the hardware gives it (docs/model.md §2): 2.82 x 1.4 m, cue of radius 0.3 m at the
# centre, w_max 90 s, 0.14 m/s, six actions, the 20 cm range-and-bearing ring, the turn rate the
# wheels allow (2 x 0.14 m/s / 0.110 m axle), 30 deg of odometry noise standing in for the real
# robots'. The cue's width is the default 1/3 m, as on every cue (cue.sigma_m, docs/model.md §2).
dt: 0.512
duration: 7200
robots: 4
arena: {width: 2.82, height: 1.4}
cue: {x: 1.41, y: 0.7, radius: 0.3}
landmarks: {per_wall: 3}
robot: {max_turn_rate: 2.545454545454546}
sensing: {r_col: 0.2}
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
