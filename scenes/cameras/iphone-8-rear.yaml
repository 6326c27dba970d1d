# Apple iPhone 8 rear camera (12 MP, 1.22 um pixels, f/1.8, 3.99 mm), saving JPEGs through its ISP.
# "published" = Apple's specification or the phone's EXIF; "chosen" = not published, a typical
# value for such a sensor.
name: iPhone 8 rear
resolution_px: [4032, 3024]        # published
pixel_size_mm: [0.00122, 0.00122]  # published
focal_length_mm: 3.99              # published (EXIF); fx = fy = 3270 px, about 63 x 50 degrees
principal_point_px: [2015.5, 1511.5]   # chosen: the image centre
distortion: {k1: 0.02, k2: -0.04, p1: 0.0, p2: 0.0, k3: 0.0}   # chosen
sensor:
  exposure_s: 5.0e-5               # chosen: 1/20000 s
  f_number: 1.8                    # published
  quantum_efficiency: 0.6          # chosen
  full_well_e: 5000                # chosen (1.22 um pixel)
  read_noise_e: 2.0                # chosen
  dark_current_e_per_s: 15         # chosen
  gain_dn_per_e: 0.6               # chosen
  bit_depth: 10                    # chosen
  black_level_dn: 64               # chosen
  prnu: 0.01                       # chosen
  dsnu_e: 1.2                      # chosen
  row_time_s: 9.0e-6               # chosen: ~27 ms to read 3024 rows
  readout: rows
  blooming: true
  output: jpeg                     # the phone saves JPEGs (HEIF since iOS 11; JPEG here)
  jpeg_quality: 90                 # chosen
  bayer: true
  gamma: 2.2                       # chosen: sRGB-like tone curve
  white_balance: [1.0, 1.0, 1.0]
