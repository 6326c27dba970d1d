# Google Pixel 3 rear camera (Sony IMX363: 12.2 MP, 1.4 um dual-pixel, f/1.8), used as a raw camera
# (16-bit PNG of the linear raw values, as a DNG would give).  "published" = Google's / Sony's
# specification or the phone's EXIF; "chosen" = not published, a typical value for such a sensor.
name: Pixel 3 rear
resolution_px: [4032, 3024]        # published
pixel_size_mm: [0.0014, 0.0014]    # published
focal_length_mm: 4.44              # published (EXIF); fx = fy = 3171 px, about 65 x 51 degrees
principal_point_px: [2015.5, 1511.5]   # chosen: the image centre
distortion: {k1: 0.03, k2: -0.05, p1: 0.0, p2: 0.0, k3: 0.0}   # chosen: residual after the lens
sensor:
  exposure_s: 5.0e-5               # chosen: 1/20000 s
  f_number: 1.8                    # published
  quantum_efficiency: 0.6          # chosen
  full_well_e: 6500                # chosen (1.4 um pixel)
  read_noise_e: 1.8                # chosen
  dark_current_e_per_s: 15         # chosen
  gain_dn_per_e: 0.5               # chosen: about ISO 200
  bit_depth: 10                    # published: 10-bit raw
  black_level_dn: 64               # chosen
  prnu: 0.008                      # chosen
  dsnu_e: 1.0                      # chosen
  row_time_s: 8.0e-6               # chosen: ~24 ms to read 3024 rows
  readout: rows
  blooming: true
  output: png16                    # raw-like output
