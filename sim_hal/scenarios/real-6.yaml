# The N = 6 real-robot arena (§4.2, Table 2, Fig. 6) in simulation, with the real Kobot's physics
# as real-4 (docs/model.md §2): 2.82 x 2.82 m, cue of radius 0.45 m at the centre, the 20 cm ring,
# the wheels' turn rate, 30 deg of odometry noise.
dt: 0.512
duration: 7200
robots: 6
arena: {width: 2.82, height: 2.82}
cue: {x: 1.41, y: 1.41, radius: 0.45}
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
      angles_deg: [60, 90, 120]
