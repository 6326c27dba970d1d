# A small scene for tests and CI: renders in seconds, but exercises everything that matters
# (lens distortion, a yawed camera, LED subsets, frequency ids).
schema: occbench/scene-v1
name: ci-small
seed: 7
room:
  size_m: [2.0, 2.0, 2.2]
  materials: {floor: {reflectance: 0.3}, walls: {reflectance: 0.7}, ceiling: {reflectance: 0.8}}
  ambient: {type: none}
leds:
  layout: {type: grid, rows: 3, cols: 3, pitch_m: [0.5, 0.5], center_m: [1.0, 1.0]}
  height_m: 2.2
  shape: {type: disk, radius_m: 0.08}     # big enough for >= 3 stripe periods at 2 kHz
  luminous_flux_lm: 450
  activation_order: [0, 2, 6, 8, 4, 1, 7, 3, 5]
  counts: [4, 9]
  modulation:
    type: frequency
    frequencies_hz: [2000, 2500, 3000, 3500, 4000, 4500, 5000, 5500, 6000]
    duty: 0.5
camera:
  name: ci-small phone (chosen)
  resolution_px: [640, 480]
  pixel_size_mm: [0.0025, 0.0025]
  focal_length_mm: 1.0                    # fx = fy = 400 px: about 77 x 62 degrees
  principal_point_px: [322.5, 237.0]
  distortion: {k1: -0.12, k2: 0.03, p1: 0.001, p2: -0.0008, k3: 0.0}
  sensor: {exposure_s: 2.0e-5, f_number: 2.0, quantum_efficiency: 0.6, full_well_e: 6000,
           read_noise_e: 2.5, dark_current_e_per_s: 10, gain_dn_per_e: 0.17, bit_depth: 10,
           black_level_dn: 3, prnu: 0.01, dsnu_e: 1.0, row_time_s: 5.0e-5, output: png16}
poses:
  type: grid
  x_m: {start: 0.7, stop: 1.3, num: 2}
  y_m: {start: 0.7, stop: 1.3, num: 2}
  z_m: 0.0
  orientation: {yaw_deg: 25, tilt_deg: 0, jitter_deg: 0}
imu: {tilt_sigma_deg: 0.5, yaw_sigma_deg: 3.0}
render: {variant: llvm_ad_rgb, spp: 32, max_depth: 3, scale: 1.0}
