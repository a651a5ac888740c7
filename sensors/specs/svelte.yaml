# GelSight Svelte: Zhao & Adelson, "GelSight Svelte: a human finger-shaped single-camera tactile robot finger with
# large sensing coverage and proprioceptive sensing" (IROS 2023): a curved, human-finger-sized gel seen by one
# camera through curved mirrors; stiffer gel, gantry range 1.5-5 N (T3 paper). Numbers are estimates unless a
# source is named.
name: svelte
encoder: svelte                  # FoTa encoder name
description: GelSight Svelte, long finger-shaped gel curved along both axes, stiff
gel:
  shape: finger                  # Zhao & Adelson 2023: curved, human-finger shaped
  finger_radius_x_mm: 11.0       # estimate: across the finger
  finger_radius_y_mm: 90.0       # estimate: along the finger
  width_mm: 18.0                 # estimate
  height_mm: 44.0                # estimate
  thickness_mm: 2.5              # estimate
  E_MPa: 0.8                     # estimate: stiffer gel (T3 paper: 1.5-5 N for Svelte)
  nu: 0.48                       # estimate: nearly incompressible silicone
mechanics:
  dx_mm: 0.14                    # choice: 129 x 314 grid
  active_area_mm: [12.0, 38.0]   # estimate
  force_range_N: [1.5, 5.0]      # T3 paper, appendix (CNC gantry thresholds for Mini and Svelte)
camera:
  resolution: [320, 240]         # estimate: portrait frames along the finger
  distance_mm: 45.0              # estimate (the mirrors fold a longer optical path)
  view_width_mm: 26.0            # estimate: the finger outline shows against the housing
optics:
  leds:                          # estimate: coloured LEDs at the finger base and the sides
    - colour: [1.0, 0.25, 0.2]   # red from the left side
      intensity: 1.1             # estimate
      position_mm: [-13.0, 5.0, -8.0]
      half_distance_mm: 30.0     # estimate
    - colour: [0.2, 0.35, 1.0]   # blue from the right side
      intensity: 1.1             # estimate
      position_mm: [13.0, 5.0, -8.0]
      half_distance_mm: 30.0     # estimate
    - colour: [0.3, 1.0, 0.35]   # green from the base
      intensity: 1.0             # estimate
      position_mm: [0.0, 25.0, -8.0]
      half_distance_mm: 30.0     # estimate
  albedo: [0.9, 0.9, 0.9]        # estimate
  specular: 0.15                 # estimate
  shininess: 12.0                # estimate
  ambient: [0.05, 0.05, 0.05]    # estimate
  vignetting: 0.35               # estimate
  noise_std: 2.0                 # estimate
  jpeg_quality: 85               # estimate
  housing_colour: [0.02, 0.02, 0.03]
  background: render
