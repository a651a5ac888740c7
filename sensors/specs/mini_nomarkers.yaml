# GelSight Mini (GelSight Inc., 2022), the gel without markers, as in taxim's real Mini frames. Sources: GelSight
# Mini product page/datasheet (https://www.gelsight.com/gelsightmini/: sensing area 18.6 x 14.3 mm), taxim's bundled
# Mini calibration data (real frames, 0.0295 mm/pixel at 480x640), the T3 paper (gantry range 1.5-5 N, stiffer gel).
name: mini_nomarkers
encoder: mini                    # FoTa encoder name
description: GelSight Mini without markers (the gel of taxim's real Mini frames), real no-contact frame as background
gel:
  shape: flat                    # datasheet: flat sensing surface; taxim's gelmap.npy for the Mini is constant
  width_mm: 19.2                 # estimate: the gel is a little larger than the 18.88 mm the camera sees
  height_mm: 14.4                # estimate: a little larger than the 14.16 mm seen (taxim: 480 px x 0.0295)
  thickness_mm: 3.0              # estimate (no published figure found)
  E_MPa: 0.6                     # estimate: E* = 0.78 MPa, 2.6x the GelSight E* ~ 0.3 MPa (T3 paper: higher stiffness)
  nu: 0.48                       # estimate: nearly incompressible silicone
mechanics:
  dx_mm: 0.06                    # choice: 320 x 240 grid
  active_area_mm: [16.0, 12.0]   # estimate: keep probe centres 1.4 mm inside the gel edge
  force_range_N: [1.5, 5.0]      # T3 paper, appendix (CNC gantry thresholds for Mini and Svelte)
camera:
  resolution: [240, 320]         # estimate: FoTa Mini frames are 4:3 (the sensor streams 320x240 and larger)
  distance_mm: 18.0              # estimate
  view_width_mm: 18.88           # taxim calibration: 640 px x 0.0295 mm/px
optics:
  leds:                          # three LEDs; colours, intensities, positions fitted by bench/bench_fidelity.py --fit
                                 # (least squares on 12 of taxim's 24 real Mini ball presses; scored on the others)
    - colour: [1.0, 0.0, 0.0]    # red from the upper left (fitted; real frames: red above, magenta left of a press)
      intensity: 0.627           # fitted
      position_mm: [-4.9, -12.65, -4.12]   # fitted
      half_distance_mm: 25.0     # estimate
    - colour: [0.568, 1.0, 0.492]  # green/cyan from the right (fitted)
      intensity: 0.387           # fitted
      position_mm: [15.34, -2.53, -3.55]   # fitted
      half_distance_mm: 25.0     # estimate
    - colour: [0.0, 0.297, 1.0]  # blue from the lower left (fitted)
      intensity: 0.391           # fitted
      position_mm: [-5.91, 13.54, -4.02]   # fitted
      half_distance_mm: 25.0     # estimate
  albedo: [0.8, 0.8, 0.8]        # estimate (grey matte coating)
  specular: 0.162                # fitted (with shininess 1 a broad lobe about the half vector)
  shininess: 1.0                 # fitted (at its lower bound)
  ambient: [0.12, 0.12, 0.12]    # estimate
  vignetting: 0.0                # the real frame already holds the lens vignetting
  noise_std: 1.5                 # estimate: grey-level noise of the real frames' flat regions
  jpeg_quality: 90               # choice
  background: taxim:gelsight_mini  # real no-contact frame (taxim calibration data, MIT licence)
  calibration: tacsim:mini       # learned shading, fitted on taxim's even presses
                                 # (sensors/calibrate_builtins.py); --set optics.calibration=none: the LED model above
