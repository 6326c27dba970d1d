# Samsung Galaxy J7 Pro (SM-J730GM) front camera as the phone really is (not the study's table):
# a 13 MP sensor with 1.12 um pixels behind an f/1.9 lens, saving JPEGs through its ISP.
# "published" = Samsung's specification; "study" = the study's Table II; "chosen" = not
# published, set to a typical value for a 1.12 um phone sensor of its generation.
name: SM-J730GM front
resolution_px: [3096, 4128]        # published 13 MP (4128 x 3096), held in portrait as in the study
pixel_size_mm: [0.00112, 0.00112]  # published
focal_length_mm: 3.0               # study (Table II); fx = fy = 2679 px, about 60 x 75 degrees
principal_point_px: [1547.5, 2063.5]   # chosen: the image centre
distortion: {k1: 0.06, k2: -0.12, p1: 0.0, p2: 0.0, k3: 0.05}   # chosen: a mild wide-angle lens
sensor:
  exposure_s: 5.0e-5               # chosen: a short manual exposure (1/20000 s), as OCC needs
  f_number: 1.9                    # published
  quantum_efficiency: 0.55         # chosen
  full_well_e: 4600                # chosen (1.12 um pixel)
  read_noise_e: 2.2                # chosen
  dark_current_e_per_s: 20         # chosen
  gain_dn_per_e: 0.8               # chosen: analog gain of about ISO 400 (short exposure)
  bit_depth: 10                    # chosen: 10-bit raw
  black_level_dn: 64               # chosen
  prnu: 0.01                       # chosen
  dsnu_e: 1.5                      # chosen
  row_time_s: 1.0e-5               # chosen: ~31 ms to read the sensor's 3096 rows
  readout: columns                 # the sensor reads its rows along the long side: in a portrait
                                   # image they are columns, so the stripes run top to bottom
  blooming: true
  output: jpeg                     # the phone saves JPEGs
  jpeg_quality: 92                 # chosen
  bayer: true                      # RGGB colour filter, demosaiced by the ISP
  gamma: 2.2                       # chosen: sRGB-like tone curve
  white_balance: [1.0, 1.0, 1.0]
