# Nokia Lumia 1020 rear camera as the Luxapose study (MobiCom 2014) used it: 7712 x 4352 px (the
# 16:9 crop of the 41 MP sensor), f = 5620 px, 47 540 rows/s, JPEG.  "stated" = given by the
# study's figures as quoted in issue 14; "derived" = computed from stated values; "chosen" = not
# stated, a typical value for such a phone (some are the phone's published specification).
name: Lumia 1020 rear
resolution_px: [7712, 4352]        # stated
pixel_size_mm: [0.00112, 0.00112]  # stated: 1.12 um
focal_length_mm: 6.2944            # derived: 5620 px x 1.12 um (fx = fy = 5620 px, 69 x 42 degrees)
principal_point_px: [3855.5, 2175.5]   # chosen: the image centre
distortion: {k1: 0.0, k2: 0.0, p1: 0.0, p2: 0.0, k3: 0.0}   # chosen: none
sensor:
  exposure_s: 6.25e-5              # chosen: 1/16000 s (stated: faster than 1/8000 s)
  f_number: 2.2                    # chosen (the phone's published f/2.2)
  quantum_efficiency: 0.55         # chosen
  full_well_e: 4000                # chosen (1.12 um pixel)
  read_noise_e: 1.5                # chosen
  dark_current_e_per_s: 15         # chosen
  gain_dn_per_e: 0.25              # chosen: full well at 1000 of 1023 DN
  bit_depth: 10                    # chosen
  black_level_dn: 16               # chosen
  prnu: 0.01                       # chosen
  dsnu_e: 0.5                      # chosen
  row_time_s: 2.1035e-5            # stated: 47 540 rows/s (1 / 47540 s a row)
  readout: rows                    # stated (rows/s)
  blooming: true
  output: jpeg                     # stated: the photos are JPEGs
  jpeg_quality: 90                 # chosen
  bayer: true                      # chosen: a colour JPEG
  gamma: 2.2                       # chosen: an sRGB-like tone curve
  white_balance: [1.0, 1.0, 1.0]   # chosen
optics:                            # chosen: the glow around a bulb (benchmark/render/optics.py), set so
  psf:                             # that the rig's bulbs look as in the study's photos (issue 14:
    core_sigma_px: 0.8             # ~130 clipped px, light above 5 % of the peak some 90 x 73 px,
    glare_fraction: 0.4            # above 2 % some 129 x 111 px): the lens's glare and the bulbs'
    glare_scale_px: 14.0           # diffusers together (a diffuser's halo would belong to the LED;
    glare_exponent: 6.0            # the scene has no such field, so it is folded in here)
    glare_radius_px: 300
