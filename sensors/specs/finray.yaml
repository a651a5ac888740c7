# GelSight Fin Ray: Liu & Adelson, "GelSight Fin Ray: incorporating tactile sensing into a soft compliant robotic
# gripper" (RoboSoft 2022): a long gel on the face of a Fin Ray finger, lit from the finger's base; FoTa has two
# Fin Ray variants, no markers (T3 paper, datasets table). Numbers are estimates unless a source is named.
name: finray
encoder: finray                  # FoTa encoder name (shared by both variants)
description: GelSight Fin Ray, long flat gel lit from the finger base, light fading towards the tip
gel:
  shape: flat                    # estimate: the gel pad is flat on the finger face
  width_mm: 18.0                 # estimate
  height_mm: 30.0                # estimate
  thickness_mm: 3.0              # estimate
  E_MPa: 0.25                    # estimate
  nu: 0.48                       # estimate: nearly incompressible silicone
mechanics:
  dx_mm: 0.1                     # choice: 180 x 300 grid
  active_area_mm: [14.0, 26.0]   # estimate
  force_range_N: [0.3, 2.1]      # T3 paper default gantry range
camera:
  resolution: [320, 240]         # estimate: portrait frames along the finger
  distance_mm: 30.0              # estimate
  view_width_mm: 17.0            # estimate
optics:
  leds:                          # estimate: RGB LEDs at the base (bottom of the image), shining along the gel
    - colour: [1.0, 0.2, 0.15]   # red, base left
      intensity: 1.8             # estimate
      position_mm: [-6.0, 16.5, -4.0]
      half_distance_mm: 16.0     # estimate
    - colour: [0.15, 1.0, 0.25]  # green, base centre
      intensity: 1.8             # estimate
      position_mm: [0.0, 17.0, -4.0]
      half_distance_mm: 16.0     # estimate
    - colour: [0.2, 0.3, 1.0]    # blue, base right
      intensity: 1.8             # estimate
      position_mm: [6.0, 16.5, -4.0]
      half_distance_mm: 16.0     # estimate
  albedo: [0.9, 0.9, 0.9]        # estimate
  specular: 0.1                  # estimate
  shininess: 10.0                # estimate
  ambient: [0.22, 0.22, 0.25]    # estimate: light scattered inside the finger
  vignetting: 0.3                # estimate
  noise_std: 2.0                 # estimate
  jpeg_quality: 85               # estimate
  background: render
