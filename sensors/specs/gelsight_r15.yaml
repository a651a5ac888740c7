# GelSight R1.5, the sensor whose real calibration data ships with taxim (Si & Yuan, "Taxim: an example-based
# simulation model for GelSight tactile sensors", RA-L 2022; PyPI package taxim, MIT licence): a real no-contact
# frame and real 2 mm-ball presses at 480x640, 0.0295 mm/pixel, and a gel height map (gelmap.npy).
name: gelsight_r15
encoder: gs_green                # estimate: the GelSight R1.5 is a GelSight'17-family sensor
description: GelSight R1.5 (taxim's real calibration sensor), domed gel, real no-contact frame as background
gel:
  shape: dome                    # taxim gelmap.npy: a spherical cap
  dome_radius_mm: 50.0           # least-squares sphere fit to taxim's gelmap.npy: R = 50.01 mm, rms residual 0.8 um
  width_mm: 18.88                # taxim: 640 px x 0.0295 mm/px (the gel fills the image)
  height_mm: 14.16               # taxim: 480 px x 0.0295 mm/px
  thickness_mm: 4.0              # estimate
  E_MPa: 0.23                    # estimate: E* = E / (1 - nu^2) = 0.3 MPa, the typical GelSight figure (CONTACT_NOTES)
  nu: 0.48                       # estimate: nearly incompressible silicone
mechanics:
  dx_mm: 0.059                   # choice: 2 image pixels per cell, 320 x 240 grid
  active_area_mm: [16.0, 11.0]   # estimate
  force_range_N: [0.3, 2.1]      # T3 paper default gantry range
camera:
  resolution: [480, 640]         # taxim calibration frames
  distance_mm: 30.0              # estimate
  view_width_mm: 18.88           # taxim: 640 px x 0.0295 mm/px
optics:
  leds:                          # three LEDs; colours, intensities, positions fitted by bench/bench_fidelity.py --fit
                                 # (least squares on 24 of taxim's 48 real R1.5 ball presses; scored on the others)
    - colour: [0.39, 1.0, 0.0]   # green from the top of the image (fitted)
      intensity: 0.324           # fitted
      position_mm: [-0.84, -14.94, -3.55]  # fitted
      half_distance_mm: 30.0     # estimate
    - colour: [1.0, 0.0, 0.086]  # red from the right (fitted)
      intensity: 0.418           # fitted
      position_mm: [15.6, 5.2, -3.76]      # fitted
      half_distance_mm: 30.0     # estimate
    - colour: [0.002, 0.359, 1.0]  # blue from the lower left (fitted)
      intensity: 0.299           # fitted
      position_mm: [-13.34, 9.16, -3.04]   # fitted
      half_distance_mm: 30.0     # estimate
  albedo: [0.8, 0.8, 0.8]        # estimate
  specular: 0.263                # fitted (with shininess 1 a broad lobe about the half vector)
  shininess: 1.0                 # fitted (at its lower bound)
  ambient: [0.2, 0.2, 0.2]       # estimate (cancels against the real background frame)
  vignetting: 0.0                # the real frame already holds the vignetting
  noise_std: 1.0                 # estimate
  jpeg_quality: 90               # choice
  background: taxim:gelsight     # real no-contact frame (taxim calibration data, MIT licence)
  calibration: tacsim:gelsight_r15  # learned shading, fitted on taxim's even presses
                                 # (sensors/calibrate_builtins.py); --set optics.calibration=none: the LED model above
