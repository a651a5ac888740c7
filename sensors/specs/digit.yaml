# DIGIT: Lambeta et al., "DIGIT: a novel design for a low-cost compact high-resolution tactile sensor with
# application to in-hand manipulation" (RA-L 2020): RGB LEDs lighting the elastomer from the sides, QVGA frames
# in portrait; FoTa's DIGIT data (TVL, tool objects) has no markers. Numbers are estimates unless a source is named.
name: digit
encoder: digit                   # FoTa encoder name
description: DIGIT, flat gel in portrait, red/green/blue LEDs from three sides
gel:
  shape: flat                    # estimate
  width_mm: 16.0                 # estimate: about 19 x 16 mm sensing field
  height_mm: 19.0                # estimate
  thickness_mm: 2.5              # estimate
  E_MPa: 0.3                     # estimate
  nu: 0.48                       # estimate: nearly incompressible silicone
mechanics:
  dx_mm: 0.07                    # choice: 229 x 271 grid
  active_area_mm: [13.0, 16.0]   # estimate
  force_range_N: [0.3, 2.1]      # T3 paper default gantry range
camera:
  resolution: [320, 240]         # QVGA in portrait (Lambeta et al. 2020: QVGA at 60 fps)
  distance_mm: 15.0              # estimate: a compact sensor with a wide lens
  view_width_mm: 14.0            # estimate: the image stays on the gel (14 x 18.7 mm)
optics:
  leds:                          # estimate: one LED per colour on three sides, close to the gel (bright lobes)
    - colour: [1.0, 0.25, 0.15]  # red from the left
      intensity: 1.3             # estimate
      position_mm: [-9.0, 2.0, -2.0]
      half_distance_mm: 7.0      # estimate
    - colour: [0.2, 1.0, 0.3]    # green from the bottom
      intensity: 1.3             # estimate
      position_mm: [0.0, 10.5, -2.0]
      half_distance_mm: 7.0      # estimate
    - colour: [0.2, 0.35, 1.0]   # blue from the right
      intensity: 1.3             # estimate
      position_mm: [9.0, 2.0, -2.0]
      half_distance_mm: 7.0      # estimate
  albedo: [0.9, 0.9, 0.9]        # estimate
  specular: 0.25                 # estimate: DIGIT gels look a little glossy
  shininess: 20.0                # estimate
  ambient: [0.3, 0.3, 0.33]      # estimate: bright, diffuse interior
  vignetting: 0.3                # estimate
  noise_std: 2.5                 # estimate
  jpeg_quality: 85               # estimate
  background: render
