# GelSight'17: the fingertip GelSight of Dong, Yuan & Adelson, "Improved GelSight tactile sensor for measuring
# geometry and slip" (IROS 2017), the sensor of FoTa's VisGel, Touch-and-Go, Calandra'17 and Yuan'18 sets (T3
# paper, Table of datasets: markers yes). Numbers below are estimates unless a source is named.
name: gs_green
encoder: gs_green                # FoTa encoder of the GelSight'17 family
description: GelSight'17 fingertip, flat gel with black markers, green-dominant side lighting
gel:
  shape: flat                    # Dong et al. 2017: flat sensing pad
  width_mm: 18.0                 # estimate
  height_mm: 14.0                # estimate
  thickness_mm: 2.0              # estimate
  E_MPa: 0.25                    # estimate (soft GelSight silicone)
  nu: 0.48                       # estimate: nearly incompressible silicone
mechanics:
  dx_mm: 0.06                    # choice: 300 x 233 grid
  active_area_mm: [15.0, 11.0]   # estimate
  force_range_N: [0.3, 2.1]      # T3 paper default gantry range
camera:
  resolution: [240, 320]         # estimate (4:3 webcam frames, downsampled)
  distance_mm: 25.0              # estimate
  view_width_mm: 17.0            # estimate: the camera sees most of the pad
optics:
  leds:                          # estimate: LEDs on four sides, two of them green (FoTa's frames look green)
    - colour: [0.15, 1.0, 0.25]  # green from the top edge
      intensity: 1.2             # estimate
      position_mm: [0.0, -10.0, -2.5]
      half_distance_mm: 14.0     # estimate
    - colour: [0.15, 1.0, 0.35]  # green from the bottom edge
      intensity: 1.0             # estimate
      position_mm: [0.0, 10.0, -2.5]
      half_distance_mm: 14.0     # estimate
    - colour: [1.0, 0.2, 0.15]   # red from the left edge
      intensity: 0.9             # estimate
      position_mm: [-12.0, 0.0, -2.5]
      half_distance_mm: 14.0     # estimate
    - colour: [0.2, 0.3, 1.0]    # blue from the right edge
      intensity: 0.9             # estimate
      position_mm: [12.0, 0.0, -2.5]
      half_distance_mm: 14.0     # estimate
  albedo: [0.85, 0.85, 0.85]     # estimate
  specular: 0.15                 # estimate
  shininess: 12.0                # estimate
  ambient: [0.05, 0.1, 0.06]     # estimate
  vignetting: 0.35               # estimate (webcam lens)
  noise_std: 2.0                 # estimate
  jpeg_quality: 85               # estimate (FoTa stores JPEG)
  background: render
markers:
  pitch_mm: 1.2                  # estimate: a dense black dot grid
  radius_mm: 0.22                # estimate
  colour: [0.04, 0.05, 0.04]     # black dots
  jitter: 0.05                   # estimate: real moulded dot grids are slightly irregular
