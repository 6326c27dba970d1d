# Samsung Galaxy J7 Pro (SM-J730GM) front camera, exactly as the study's Table II states it.
# The table is not self-consistent: 3096 x 0.006 mm = 18.6 mm but 4128 x 0.003 mm = 12.4 mm, and
# the values imply fx = 500 px, fy = 1000 px (a field of view of about 144 x 128 degrees, far wider
# than a phone's front camera).  This file reproduces the table literally on purpose; see
# sm-j730gm-front.yaml for the real phone.
name: SM-J730GM (paper table)
resolution_px: [3096, 4128]        # stated
pixel_size_mm: [0.006, 0.003]      # stated
focal_length_mm: 3.0               # stated
principal_point_px: [1548, 2064]   # stated
distortion: {k1: 0.0, k2: 0.0, p1: 0.0, p2: 0.0, k3: 0.0}   # chosen: the study models none
sensor:                            # chosen (not stated): a typical small phone sensor
  exposure_s: 1.0e-5               # a phone's shortest exposure; OCC needs short exposures
  f_number: 1.9
  quantum_efficiency: 0.6
  full_well_e: 6000
  read_noise_e: 2.5
  dark_current_e_per_s: 10
  gain_dn_per_e: 0.17
  bit_depth: 10
  black_level_dn: 3                # keeps the dark noise above zero; full well still lands at 1023
  prnu: 0.01
  dsnu_e: 1.0
  row_time_s: 1.0e-5
  output: png16
