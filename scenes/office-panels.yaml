# An office as it is (issue 18): 60 x 60 cm LED panels in a 1.2 m grid, a glossy table with a
# flickering desk lamp on it, coloured walls, a window, a phone held in the hand with its front
# camera looking up at the ceiling, and ids read from the light.
#   occbench run scenes/office-panels.yaml --out out/office-panels
# Ground truth: each panel's centre.  Frames with a panel cut by the frame edge are flagged
# (n_cut_frames, rmse_3d_uncut_m).  A glossy surface reflects each light in that light's layer, so
# its mirror images carry the light's modulation; but a front camera looking up never sees the
# table or the floor (they are below its horizon at any tilt here): their gloss reaches the
# frames only as light bounced onto the ceiling and walls (where the panels' own fine stripes
# show too).
# A whiteboard on a wall is what it does see in the gloss: the panels' mirror images in it
# (room.furniture below; n_mirror_frames, rmse_3d_unmirrored_m).
#
# Every number is chosen unless it says otherwise; why:
# - the room: a 4.8 x 3.6 m two-desk office under a suspended ceiling 3.0 m high (offices have
#   2.7 to 3.0 m ceilings); its 0.6 m tiles hold a panel in every other tile each way (the usual
#   1.2 m grid): 4 x 3 panels over the whole ceiling, so that no pose is under a dark margin.
# - the camera: the front camera is the one that faces the ceiling while the user looks at the
#   screen; the widest front camera of its generation (the Pixel 3's wide one, 97 degrees
#   diagonal: cameras/pixel-3-front-wide.yaml; read raw, as an OCC app would, and because a
#   JPEG frame's centroid-noise table needs plain exposures, about 4 times the render's cost),
#   because a 1.2 m grid seen from hand height is sparse.  Whole panels in view (benchmark.core.frames.visible; tests/test_office_panels.py):
#   over these 20 poses 2.85 on average, 60 % of the frames with 3 or more; over 200 poses 2.9 and
#   62 %, against 2.0 and 27 % with sm-j730gm-front (88 degrees), 2.0 and 28 % under a 2.7 m
#   ceiling, and 7 % in the first draft (a 6 x 4.8 x 2.8 m room with the panels in its middle,
#   sm-j730gm-front).  A frame with fewer than 3 is a failure, as it is in a real office.
# - the poses: as office-handheld (hand height, a hand's tilt, any heading), still (no motion).
#   20 poses, spp 4 and led_spp 32 (the default would be 16 x spp = 64) at an eighth of the
#   camera's resolution (306 x 408 px, a panel about 75 px across): the cost the
#   leaderboard can pay on a laptop.  Measured on the shared 2-core machine: `occbench run` 8 min
#   3 s wall, 329 CPU-s (the render 7 min 39 s, about 20 s a pose; every solver, decoded, ~25 s);
#   `render --poses 2` 58 s, 27 CPU-s (with spp 8 and a JPEG camera: 5 min 44 s, 208 CPU-s).
schema: occbench/scene-v1
name: office-panels
seed: 20261218
room:
  size_m: [4.8, 3.6, 3.0]                   # width, depth, height
  materials:
    floor: {reflectance: [0.32, 0.22, 0.14], texture: {type: wood}, roughness: 0.3}   # lacquered wood
    walls: {reflectance: [0.78, 0.72, 0.56], texture: {type: paint, contrast: 0.15}}  # warm paint
    ceiling: {reflectance: 0.85, texture: {type: tiles, scale_m: 0.6}}               # 0.6 m tiles
  furniture:
    - {type: table, center_m: [2.4, 1.8], size_m: [1.6, 0.8], yaw_deg: 10,
       reflectance: [0.55, 0.55, 0.58], roughness: 0.05}                 # a polished table top
    - {type: shelf, center_m: [0.2, 1.8], size_m: [1.2, 0.35], yaw_deg: 90, height_m: 1.8,
       reflectance: [0.35, 0.25, 0.2]}                                   # against wall x0
    # A whiteboard (240 x 120 cm, its top at 2.1 m, on wall y0 across from the window): the
    # glossy surface a phone that looks up does see, and in it mirror images of the panels that
    # blink at their panels' frequencies.  Melamine or enamel: a near-mirror coat (roughness 0.02).
    # Frames with a panel's mirror image in it (benchmark.world.mirrors; truth/mirror_images.csv;
    # n_mirror_frames): 2 of these 20 poses (10 %), 16 % of 200, none of them whole; the table
    # and the floor show none.
    - {type: board, wall: y0, center_m: [2.4, 1.5], size_m: [2.4, 1.2],
       reflectance: 0.8, roughness: 0.02}
  ambient:
    # an overcast sky through the glazing: about 3000 cd/m2 (10 W/m2/sr at 300 lm/W)
    - {type: window, wall: y1, center_m: [2.4, 1.6], size_m: [2.0, 1.2], radiance_w_m2_sr: 10.0}
    # a desk lamp on the table, its shade's mouth (r = 0.1 m) 0.2 m above the top, facing down,
    # 500 lm; on 50 Hz mains through an unsmoothed driver: 100 Hz at full depth.  It is below
    # every camera (z >= 1.0 m), which the scene check requires (it could hide a panel).
    - {type: fixture, center_m: [1.85, 1.75], radius_m: 0.1, height_m: 0.95, facing: down,
       luminous_flux_lm: 500, flicker_hz: 100, flicker_depth: 1.0}
leds:
  layout: {type: grid, rows: 3, cols: 4, pitch_m: [1.2, 1.2]}   # centred: x 0.6..4.2, y 0.6..3.0
  height_m: 3.0                             # in the ceiling
  shape: {type: rectangle, size_m: [0.6, 0.6]}
  luminous_flux_lm: 3600                    # a typical 60 x 60 cm office panel (3000 to 4000 lm)
  # The frequencies fit the camera as rendered (an eighth of its lines: 80 us a line, so 6.25 kHz
  # is the line-sampling Nyquist limit), as an OCC system picks them for its camera: a stripe
  # period of about 4 lines or more (1/(3.2 kHz x 80 us) = 3.9 lines: the fundamental well inside
  # Nyquist, and the square wave's 3rd harmonic aliased to 12.5 - 9.6 = 2.9 kHz, a fifth of the
  # fundamental) and at most 12.5 lines (1 kHz), so a whole panel (45 to 75 lines) spans 3.6 to 19
  # periods and a cut one of 25 lines still 2; 200 Hz apart, more than 1/(6 ms) = 170 Hz, the
  # frequency resolution of a 75-line panel.  (2 to 6.4 kHz, the first choice, put 6.4 kHz above
  # Nyquist, aliased next to 6.0 kHz, and periods of 2 to 4 lines on most panels.)
  modulation: {type: frequency, start_hz: 1000, step_hz: 200, duty: 0.5}   # 1.0 to 3.2 kHz
camera: pixel-3-front-wide
poses:
  type: random
  count: 20
  margin_m: 0.4
  z_m: [1.0, 1.4]                           # hand height (as office-handheld)
  tilt_deg: {distribution: normal, sigma_deg: 15, max_deg: 40}
  yaw_deg: [-180, 180]
imu: {tilt_sigma_deg: 1.0, yaw_sigma_deg: 3.0}
evaluation: {mode: decoded, fail_threshold_m: 0.25}
render: {variant: llvm_ad_rgb, spp: 4, led_spp: 32, max_depth: 3, scale: 0.125}
