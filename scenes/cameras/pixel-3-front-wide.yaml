# Google Pixel 3 front wide-angle camera (the second of its two 8 MP selfie cameras): the widest
# front camera of its generation, the one a positioning app would use to see the ceiling.
# "published" = Google's launch specification as reported by reviews (8 MP, f/2.2, a 97-degree
# field of view beside the 75-degree normal one: MobileSyrup's Pixel 3 XL camera review, Nov 2018;
# Droid Life, "Pixel 4's single front camera almost as wide-angle as Pixel 3's", Oct 2019; about
# 19 mm equivalent); "chosen" = not published, a typical value for a small 8 MP phone sensor.
name: Pixel 3 front wide
resolution_px: [2448, 3264]        # published 8 MP (3264 x 2448, 4:3), held in portrait
pixel_size_mm: [0.00112, 0.00112]  # chosen: 1.12 um
# derived: a 97-degree diagonal over the 4080 px diagonal: f = 2040 / tan(48.5 deg) = 1805 px,
# 2.02 mm at 1.12 um (about 68 x 84 degrees across the portrait frame)
focal_length_mm: 2.02
principal_point_px: [1223.5, 1631.5]   # chosen: the image centre
# chosen: the residual barrel distortion after the phone's own correction of the wide lens
distortion: {k1: 0.02, k2: -0.02, p1: 0.0, p2: 0.0, k3: 0.0}
sensor:                            # as sm-j730gm-front (a small phone sensor), read raw
  exposure_s: 5.0e-5               # chosen: a short manual exposure (1/20000 s), as OCC needs
  f_number: 2.2                    # published
  quantum_efficiency: 0.55         # chosen
  full_well_e: 4600                # chosen (1.12 um pixel)
  read_noise_e: 2.2                # chosen
  dark_current_e_per_s: 20         # chosen
  gain_dn_per_e: 0.8               # chosen
  bit_depth: 10                    # chosen: 10-bit raw
  black_level_dn: 64               # chosen
  prnu: 0.01                       # chosen
  dsnu_e: 1.5                      # chosen
  row_time_s: 1.0e-5               # chosen: ~24 ms to read the sensor's 2448 rows
  readout: columns                 # rows along the long side: columns of a portrait image
  blooming: true
  # chosen: read raw (Camera2's RAW_SENSOR, a 16-bit PNG of the linear values, as pixel-3-rear),
  # as an OCC app that wants linear intensities would; no ISP (Bayer, tone curve, JPEG)
  output: png16
