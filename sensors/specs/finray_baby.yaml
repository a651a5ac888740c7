# GelSight Baby Fin Ray: Liu, Ma & Adelson, "GelSight Baby Fin Ray: a compact, compliant, flexible finger with
# high-resolution tactile sensing" (RoboSoft 2023): the second, smaller Fin Ray variant in FoTa (encoder finray),
# its gel curved across the finger. Numbers are estimates unless a source is named.
name: finray_baby
encoder: finray                  # FoTa encoder name (shared by both variants)
description: GelSight Baby Fin Ray, small gel curved across the finger, lit from the base
gel:
  shape: finger                  # curved across x (a cylinder along y)
  finger_radius_x_mm: 14.0       # estimate
  width_mm: 14.0                 # estimate
  height_mm: 22.0                # estimate
  thickness_mm: 2.5              # estimate
  E_MPa: 0.25                    # estimate
  nu: 0.48                       # estimate: nearly incompressible silicone
mechanics:
  dx_mm: 0.075                   # choice: 187 x 293 grid
  active_area_mm: [10.0, 18.0]   # estimate
  force_range_N: [0.3, 2.1]      # T3 paper default gantry range
camera:
  resolution: [320, 240]         # estimate: portrait frames along the finger
  distance_mm: 20.0              # estimate
  view_width_mm: 15.0            # estimate: the gel edges and the housing show at the sides
optics:
  leds:                          # estimate: warm white and blue LEDs at the base
    - colour: [1.0, 0.55, 0.25]  # amber, base left
      intensity: 1.2             # estimate
      position_mm: [-4.0, 12.0, -4.0]
      half_distance_mm: 12.0     # estimate
    - colour: [0.25, 0.45, 1.0]  # blue, base right
      intensity: 1.2             # estimate
      position_mm: [4.0, 12.0, -4.0]
      half_distance_mm: 12.0     # estimate
    - colour: [0.3, 1.0, 0.4]    # green, from the tip
      intensity: 0.6             # estimate
      position_mm: [0.0, -12.0, -4.0]
      half_distance_mm: 12.0     # estimate
  albedo: [0.9, 0.9, 0.9]        # estimate
  specular: 0.1                  # estimate
  shininess: 10.0                # estimate
  ambient: [0.2, 0.2, 0.2]       # estimate
  vignetting: 0.3                # estimate
  noise_std: 2.0                 # estimate
  jpeg_quality: 85               # estimate
  background: render
