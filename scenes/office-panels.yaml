# DRAFT (issue 18, item 5; the rooms part): an office with ceiling panels in a 1.2 m grid, a glossy
# table, coloured walls, a mains-flicker lamp and random handheld poses, ids read from the light.
# The panels are disks of a 60 x 60 cm panel's area (r = 0.3385 m) until the LED shapes exist
# (rectangle {size_m: [0.6, 0.6]}). The desk lamp is a ceiling fixture for now (room.ambient's
# fixtures are on the ceiling), beside a window.  The front camera: a phone held to look at its
# screen points it at the ceiling.  Measured (geometry.visible over the 200 poses): 1.4 panels in
# view on average, 9.5 % of the frames with 3 or more (a 1.2 m grid seen from hand height).
#   occbench run scenes/office-panels.yaml --out out/office-panels
# Chosen: the room, its colours and gloss, the panels' flux (a typical 60 x 60 cm office panel:
# about 3600 lm), the lamp, the phone and the handheld poses (as office-handheld).
schema: occbench/scene-v1
name: office-panels
seed: 1
room:
  size_m: [6.0, 4.8, 2.8]                   # width, depth, height
  materials:
    floor: {reflectance: [0.32, 0.22, 0.14], texture: {type: wood}, roughness: 0.3}   # lacquered wood
    walls: {reflectance: [0.78, 0.72, 0.56], texture: {type: paint, contrast: 0.15}}  # warm paint
    ceiling: {reflectance: 0.85, texture: {type: tiles, scale_m: 0.6}}
  furniture:
    - {type: table, center_m: [3.0, 2.4], size_m: [1.6, 0.8], yaw_deg: 10,
       reflectance: [0.55, 0.55, 0.58], roughness: 0.05}                 # a polished table top
    - {type: shelf, center_m: [0.8, 0.25], size_m: [1.2, 0.4], height_m: 1.8,
       reflectance: [0.35, 0.25, 0.2]}
  ambient:
    - {type: window, wall: y1, center_m: [3.0, 1.6], size_m: [2.0, 1.2], radiance_w_m2_sr: 30.0}
    - {type: fixture, center_m: [5.4, 4.2], radius_m: 0.12, luminous_flux_lm: 1200,
       flicker_hz: 100, flicker_depth: 1.0}   # 50 Hz mains, an unsmoothed driver: full depth
leds:
  layout: {type: grid, rows: 3, cols: 4, pitch_m: [1.2, 1.2]}
  height_m: 2.8
  shape: {type: disk, radius_m: 0.3385}
  luminous_flux_lm: 3600
  modulation: {type: frequency, start_hz: 2000, step_hz: 400, duty: 0.5}
camera: sm-j730gm-front
poses:
  type: random
  count: 200
  margin_m: 0.4
  z_m: [1.0, 1.4]                           # hand height (chosen)
  tilt_deg: {distribution: normal, sigma_deg: 15, max_deg: 40}
  yaw_deg: [-180, 180]
imu: {tilt_sigma_deg: 1.0, yaw_sigma_deg: 3.0}
evaluation: {mode: decoded, fail_threshold_m: 0.25}
render: {variant: llvm_ad_rgb, spp: 8, max_depth: 3, scale: 0.125}
