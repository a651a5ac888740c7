# GelSight 360: Tippur & Adelson, "GelSight360: an omnidirectional camera-based tactile sensor for dexterous
# robotic manipulation" (RoboSoft 2023): a rounded fingertip seen through a fisheye lens, lit by coloured LEDs
# around its base; FoTa's Tippur'23 data has no markers (T3 paper, datasets table). Numbers are estimates unless a
# source is named.
name: gs_360
encoder: gs_360_v2               # FoTa encoder name
description: GelSight 360, round dome seen through a fisheye lens, RGB LEDs around the base
gel:
  shape: dome                    # Tippur & Adelson 2023: rounded, omnidirectional fingertip
  outline: ellipse               # round footprint
  dome_radius_mm: 14.0           # estimate
  width_mm: 26.0                 # estimate: footprint diameter
  height_mm: 26.0                # estimate
  thickness_mm: 2.5              # estimate
  E_MPa: 0.3                     # estimate
  nu: 0.48                       # estimate: nearly incompressible silicone
mechanics:
  dx_mm: 0.11                    # choice: 236 x 236 grid
  active_area_mm: [18.0, 18.0]   # estimate
  force_range_N: [0.3, 2.1]      # T3 paper default gantry range
camera:
  resolution: [240, 320]         # estimate: 4:3 frames, the round view inside
  distance_mm: 20.0              # estimate
  fov_deg: 108.0                 # estimate: wide-angle lens; with k1 the dome fills the frame height
  k1: -0.1                       # estimate: strong barrel distortion
  k2: 0.0                        # estimate
optics:
  leds:                          # estimate: red, green, blue LEDs 120 degrees apart around the base
    - colour: [1.0, 0.2, 0.15]   # red
      intensity: 1.2             # estimate
      position_mm: [0.0, -15.0, -6.0]
      half_distance_mm: 18.0     # estimate
    - colour: [0.15, 1.0, 0.25]  # green
      intensity: 1.2             # estimate
      position_mm: [13.0, 7.5, -6.0]
      half_distance_mm: 18.0     # estimate
    - colour: [0.2, 0.3, 1.0]    # blue
      intensity: 1.2             # estimate
      position_mm: [-13.0, 7.5, -6.0]
      half_distance_mm: 18.0     # estimate
  albedo: [0.9, 0.9, 0.9]        # estimate
  specular: 0.15                 # estimate
  shininess: 12.0                # estimate
  ambient: [0.06, 0.06, 0.06]    # estimate
  vignetting: 0.4                # estimate: fisheye falloff
  noise_std: 2.0                 # estimate
  jpeg_quality: 85               # estimate
  housing_colour: [0.0, 0.0, 0.0]
  background: render
