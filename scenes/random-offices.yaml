# A scene *family* for datasets at scale: every value written {uniform: [low, high]},
# {randint: [low, high]} or {choice: [...]} is drawn from the seed, each key from its own stream.
# One seed = one office (room, textures, LED layout, phone, lamp, furniture) with `poses.count` random
# phone poses in it; another seed (`occbench render scenes/random-offices.yaml --seed 17`) is
# another office.  The dataset's manifest records the office that was drawn, not this family.
#   occbench render scenes/random-offices.yaml --frames 40 --out data/ro-1     (the first 40 frames)
# Everything here is "chosen": plausible offices, not measured ones.
schema: occbench/scene-v1
name: random-offices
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
  count: 1000
  margin_m: 0.4                             # x, y: the room less 0.4 m from each wall
  z_m: [0.0, 1.0]                           # from the floor to a phone on a desk
  tilt_deg: {distribution: normal, sigma_deg: 8, max_deg: 30}
  yaw_deg: [-180, 180]
imu: {tilt_sigma_deg: 0.5, yaw_sigma_deg: 3.0}
render: {variant: llvm_ad_rgb, spp: 16, max_depth: 3, scale: 0.125}
