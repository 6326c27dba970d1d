# The Luxapose test rig (MobiCom 2014) as a scene: five frequency-modulated LEDs on a 28 x 29 inch
# frame 2.46 m above the floor, photographed from below by a Lumia 1020 (scenes/cameras/
# lumia-1020-rear.yaml).  "stated" = given by the study as quoted in issue 14; "chosen" = not stated.
# The study lists the LEDs in the rig's frame, z up, the phone below looking up: (x, y) =
# (-w/2, +l/2) 2000 Hz, (+w/2, +l/2) 2500 Hz, (+w/2, -l/2) 3000 Hz, (-w/2, -l/2) 3500 Hz and
# (0, 0) 4000 Hz, w = 28 in = 0.7112 m, l = 29 in = 0.7366 m.  Here the rig's centre is the
# room's centre (1.5, 1.5) (chosen), so every position is the stated one plus (1.5, 1.5) m.
schema: occbench/scene-v1
name: luxapose-rig
seed: 2014
room:
  size_m: [3.0, 3.0, 2.46]                # chosen: a 3 x 3 m room whose ceiling holds the rig
  materials:                              # chosen
    floor: {reflectance: 0.25}
    walls: {reflectance: 0.6}
    ceiling: {reflectance: 0.7}
  ambient: {type: none}                   # chosen: a dark room, as the study's photos are
leds:
  layout:
    type: list
    positions_m:                          # stated (rig frame) + (1.5, 1.5) m
      - [1.1444, 1.8683]                  # LED 0: 2000 Hz at (-w/2, +l/2)
      - [1.8556, 1.8683]                  # LED 1: 2500 Hz at (+w/2, +l/2)
      - [1.8556, 1.1317]                  # LED 2: 3000 Hz at (+w/2, -l/2)
      - [1.1444, 1.1317]                  # LED 3: 3500 Hz at (-w/2, -l/2)
      - [1.5, 1.5]                        # LED 4: 4000 Hz at the centre
  height_m: 2.46                          # stated
  shape: {type: disk, radius_m: 0.003}    # chosen: a bright core of 14 px from 2.46 m, its glow 20-40 px (stated)
  luminous_flux_lm: 55                    # chosen: ten times over-exposed at 1/16000 s (a clipped core)
  modulation:
    type: frequency
    frequencies_hz: [2000, 2500, 3000, 3500, 4000]   # stated, in the order of the layout
    duty: 0.5                             # chosen
camera: lumia-1020-rear
poses:
  type: grid                              # chosen: the phone on the floor, face up, under the rig
  x_m: {start: 1.3, stop: 1.7, num: 2}
  y_m: {start: 1.3, stop: 1.7, num: 2}
  z_m: 0.0
  orientation: {yaw_deg: 0, tilt_deg: 0, jitter_deg: 0}
imu: {tilt_sigma_deg: 0.5, yaw_sigma_deg: 3.0}
render: {variant: llvm_ad_rgb, spp: 16, max_depth: 3, scale: 1.0}   # chosen: full resolution
