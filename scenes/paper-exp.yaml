# The study's experiment: a 146 x 206 x 248.5 cm room with the LEDs on its ceiling.
# Values the study does not state are marked "chosen".
schema: occbench/scene-v1
name: paper-exp
seed: 20261213
room:
  size_m: [1.46, 2.06, 2.485]             # stated
  materials:                              # chosen: an ordinary office room
    floor: {reflectance: 0.25}
    walls: {reflectance: 0.6}
    ceiling: {reflectance: 0.8}
  ambient: {type: none}                   # chosen
leds:
  layout: {type: grid, rows: 3, cols: 3, pitch_m: [0.45, 0.6], center_m: [0.73, 1.03]}  # pitch chosen
  height_m: 2.485                         # stated: on the ceiling
  shape: {type: disk, radius_m: 0.075}    # chosen: a 15 cm LED downlight (>= 3 stripe periods at 4 kHz)
  luminous_flux_lm: 450                   # chosen
  activation_order: [0, 2, 6, 8, 4, 1, 7, 3, 5]   # chosen
  counts: [3, 4, 5, 6, 7, 8, 9]           # stated
  modulation:
    type: frequency
    frequencies_hz: [4000, 4500, 5000, 5500, 6000, 6500, 7000, 7500, 8000]   # chosen: 500 Hz apart
    duty: 0.5
camera: sm-j730gm-table
poses:
  type: grid                              # stated: 16 marked floor points; grid chosen
  x_m: {start: 0.2, stop: 1.26, num: 4}
  y_m: {start: 0.25, stop: 1.81, num: 4}
  z_m: 0.0
  orientation: {yaw_deg: 0, tilt_deg: 0, jitter_deg: 0}
imu: {tilt_sigma_deg: 0.5, yaw_sigma_deg: 3.0}
render: {variant: llvm_ad_rgb, spp: 16, max_depth: 4}   # full resolution (scale 1)
