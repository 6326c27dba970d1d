# A family of offices (as random-offices) with a handheld phone: a user walking at about 1 m/s,
# the phone at hand height and turning at about 30 deg/s, tilted as a hand holds it, with the
# errors of a real phone and map (the figures of paper-exp-realistic, cited there) and ids read
# from the light.  One seed = one office with 200 handheld poses.
#   occbench run scenes/office-handheld.yaml --out out/office-handheld
# The room, LEDs, furniture and phone are "chosen" (random-offices); the error figures are cited in
# paper-exp-realistic.yaml; the walking figures are a typical indoor walking speed (about 1.0 to
# 1.4 m/s, e.g. Bohannon 1997, Age and Ageing 26(1)) and a phone held while walking (chosen).
schema: occbench/scene-v1
name: office-handheld
seed: 1
room:
  size_m: {uniform: [[3.0, 3.0, 2.6], [6.0, 5.0, 3.2]]}   # width, depth, height
  materials:                                # procedural grey textures (generated, no files)
    floor: {reflectance: {uniform: [0.15, 0.40]}, texture: {type: {choice: [wood, paint]}}}
    walls: {reflectance: {uniform: [0.55, 0.85]}, texture: {type: paint, contrast: 0.15}}
    ceiling: {reflectance: {uniform: [0.70, 0.90]}, texture: {type: tiles, scale_m: {choice: [0.6, 0.625]}}}
  furniture:                                # occluders: they hide LEDs, and the ground truth knows it
    choice:
      - []
      - - {type: table, center_m: [{uniform: [0.9, 2.1]}, {uniform: [0.9, 2.1]}], yaw_deg: {uniform: [0, 180]}}
      - - {type: table, center_m: [{uniform: [0.9, 2.1]}, {uniform: [0.9, 2.1]}], yaw_deg: {uniform: [0, 180]}}
        - {type: shelf, center_m: [{uniform: [0.6, 2.4]}, 0.25], size_m: [0.9, 0.4], height_m: {uniform: [1.2, 2.0]}}
        - {type: person, center_m: [{uniform: [0.5, 2.5]}, {uniform: [0.5, 2.5]}], height_m: {uniform: [1.55, 1.95]}}
  ambient:                                  # an unmodulated ceiling lamp near a corner, or none
    choice:
      - {type: none}
      - {type: fixture, center_m: [0.35, 0.35], radius_m: 0.1, luminous_flux_lm: {uniform: [400, 1500]}}
leds:
  layout:
    choice:
      - {type: grid, rows: 4, cols: 4, pitch_m: [{uniform: [0.6, 0.75]}, {uniform: [0.6, 0.75]}]}
      - {type: hex, rows: 4, cols: 4, pitch_m: {uniform: [0.6, 0.75]}}
      - {type: random, count: {randint: [12, 16]}, min_spacing_m: 0.45, margin_m: 0.5}
  # height_m left out: the LEDs are on the ceiling, whatever height it was drawn
  shape: {type: disk, radius_m: {uniform: [0.05, 0.08]}}
  luminous_flux_lm: {uniform: [600, 1200]}
  # counts left out: every LED on (one frame per pose)
  # 1.5 to 6.0 kHz in 300 Hz steps: below half the line rate of every camera here as rendered
  # (6.25 kHz at 80 us a line, sm-j730gm-front; 2.0 to 8.0 kHz put four LEDs above it, and they
  # were read as other LEDs); 1.5 kHz still gives a 5 cm disk's blob more than one period
  modulation: {type: frequency, start_hz: 1500, step_hz: 300, duty: 0.5}
camera: {choice: [pixel-3-rear, iphone-8-rear, sm-j730gm-front]}
poses:
  type: random
  count: 200
  margin_m: 0.4                             # x, y: the room less 0.4 m from each wall
  z_m: [1.0, 1.4]                           # hand height (chosen), far above the floor for motion
  tilt_deg: {distribution: normal, sigma_deg: 15, max_deg: 40}   # a hand-held phone (chosen)
  yaw_deg: [-180, 180]
imu:
  tilt_sigma_deg: 1.0                       # a walking phone's accelerometer sees the walk too (chosen)
  yaw_sigma_deg: 3.0
  gravity_bias_sigma_deg: 0.5               # see paper-exp-realistic.yaml
  yaw_bias_sigma_deg: 5.0
  magnetic_disturbance: {sigma_deg: 10.0, correlation_m: 1.0}
errors:                                     # the figures of paper-exp-realistic.yaml (cited there)
  calibration: {focal_rel_sigma: 0.005, principal_point_sigma_px: 4.0,
                distortion_sigma: [0.01, 0.01, 0.0005, 0.0005, 0.005]}
  led_survey: {sigma_xy_m: 0.003, sigma_z_m: 0.003}
  led_tilt: {sigma_deg: 1.0}
  motion: {speed_m_s: 1.0, angular_rate_deg_s: 30.0}   # walking (see above); isotropic directions
evaluation: {mode: decoded, fail_threshold_m: 0.25}
# An eighth of the camera's resolution (the least at which the stripes still decode).  Measured on a
# shared 2-core machine: about 10 CPU-seconds a moving pose, so the 200 poses take about 35 CPU-min;
# `--frames 20` gives a quick look.  A quarter of the frames see fewer than 3 LEDs (a tilted phone at
# hand height under a 2.6 to 3.2 m ceiling): they count as failures, as in a real walk.
render: {variant: llvm_ad_rgb, spp: 8, max_depth: 3, scale: 0.125}
