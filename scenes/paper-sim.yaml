# The study's simulation (Table II): a 2 x 2 x 2 m room, 9 ceiling LEDs, 16 floor test points,
# the camera exactly as the table states it.  Values the study does not state are marked "chosen".
schema: occbench/scene-v1
name: paper-sim
seed: 20261212
room:
  size_m: [2.0, 2.0, 2.0]                 # stated: 200 x 200 x 200 cm
  materials:                              # chosen: matt white ceiling, light walls, grey floor
    floor: {reflectance: 0.3}
    walls: {reflectance: 0.7}
    ceiling: {reflectance: 0.8}
  ambient: {type: none}                   # chosen: the LEDs are the only light
leds:
  layout: {type: grid, rows: 3, cols: 3, pitch_m: [0.5, 0.5], center_m: [1.0, 1.0]}  # pitch chosen
  height_m: 2.0                           # stated: on the ceiling
  shape: {type: disk, radius_m: 0.075}    # chosen: a 15 cm LED downlight (>= 3 stripe periods at 4 kHz)
  luminous_flux_lm: 450                   # chosen: a 5 W LED
  activation_order: [0, 2, 6, 8, 4, 1, 7, 3, 5]   # chosen: corners first, then centre, then edges
  counts: [3, 4, 5, 6, 7, 8, 9]           # stated: 3 to 9 LEDs
  modulation:                             # chosen: Luxapose-style frequency ids
    type: frequency
    frequencies_hz: [4000, 4500, 5000, 5500, 6000, 6500, 7000, 7500, 8000]   # chosen: 500 Hz apart
    duty: 0.5
camera: sm-j730gm-table                   # the study's Table II, literally
poses:
  type: grid                              # stated: 16 points on the floor; 4 x 4 grid chosen
  x_m: {start: 0.25, stop: 1.75, num: 4}
  y_m: {start: 0.25, stop: 1.75, num: 4}
  z_m: 0.0
  orientation: {yaw_deg: 0, tilt_deg: 0, jitter_deg: 0}   # chosen: phone flat on the floor
imu: {tilt_sigma_deg: 0.5, yaw_sigma_deg: 3.0}            # chosen: typical phone sensors
render: {variant: llvm_ad_rgb, spp: 16, max_depth: 4}   # the study's full 3096 x 4128 (benchmarks/render_speed.py)
