# GelSight Wedge: Wang, She, Romero & Adelson, "GelSight Wedge: measuring high-resolution 3D contact geometry
# with a compact robot finger" (ICRA 2021): a compact finger lit by coloured LEDs from the sides of the gel;
# FoTa's cnc_Wedge / panda sets have no markers (T3 paper, datasets table). Numbers are estimates unless a
# source is named.
name: wedge
encoder: wedge                   # FoTa encoder name
description: GelSight Wedge finger, flat gel, red/green/blue LED strips along three edges
gel:
  shape: flat                    # estimate: the sensing pad is flat
  width_mm: 24.0                 # estimate
  height_mm: 18.0                # estimate
  thickness_mm: 2.5              # estimate
  E_MPa: 0.3                     # estimate
  nu: 0.48                       # estimate: nearly incompressible silicone
mechanics:
  dx_mm: 0.075                   # choice: 320 x 240 grid
  active_area_mm: [20.0, 14.0]   # estimate
  force_range_N: [0.3, 2.1]      # T3 paper default gantry range
camera:
  resolution: [240, 320]         # estimate
  distance_mm: 22.0              # estimate
  view_width_mm: 23.0            # estimate
optics:
  leds:                          # Wang et al. 2021: lights from different sides; strips (several LEDs) estimated
    - colour: [1.0, 0.15, 0.1]   # red strip along the left edge
      intensity: 1.6             # estimate (a strip's intensity is its total)
      position_mm: [-14.0, -8.0, -2.5]
      strip_end_mm: [-14.0, 8.0, -2.5]
      count: 4
      half_distance_mm: 8.0      # estimate: strong falloff, bright band along the edge
    - colour: [0.1, 1.0, 0.2]    # green strip along the bottom edge
      intensity: 1.6             # estimate
      position_mm: [-11.0, 11.0, -2.5]
      strip_end_mm: [11.0, 11.0, -2.5]
      count: 4
      half_distance_mm: 8.0      # estimate
    - colour: [0.15, 0.25, 1.0]  # blue strip along the right edge
      intensity: 1.6             # estimate
      position_mm: [14.0, -8.0, -2.5]
      strip_end_mm: [14.0, 8.0, -2.5]
      count: 4
      half_distance_mm: 8.0      # estimate
  albedo: [0.9, 0.9, 0.9]        # estimate
  specular: 0.2                  # estimate
  shininess: 15.0                # estimate
  ambient: [0.3, 0.3, 0.32]      # estimate: light scattered inside the housing
  vignetting: 0.25               # estimate
  noise_std: 2.0                 # estimate
  jpeg_quality: 85               # estimate
  background: render
