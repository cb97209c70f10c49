# The paper's kinematic simulation (§4.1, Table 1): 2.82 x 5.65 m, 10 robots,
# cue of radius 1 m at (1.41, 1.41), six landmarks, 44 RLA actions.
dt: 0.512
duration: 50000
robots: 10
arena: {width: 2.82, height: 5.65}
cue: {x: 1.41, y: 1.41, radius: 1.0}
landmarks: {per_wall: 3}
# the paper never gives its simulated camera's width: calibrated on Fig. 7a (docs/model.md §7.3)
sensing: {fov_deg: 180}
controller:
  beeclust: {w_max: 120, c: 5000}
  lba: {tau_e: 4}
  rla:
    actions:
      lengths: [1.25, 2.5, 3.75, 5.0]
      angles_deg: [0, 18, 36, 54, 72, 90, 108, 126, 144, 162, 180]
