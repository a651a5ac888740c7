# DenseTact 2.0: Do, Jurewicz & Kennedy, "DenseTact 2.0: optical tactile sensor for shape and force estimation"
# (ICRA 2023; DenseTact: Do & Kennedy, ICRA 2022): a round, dome-shaped gel with a randomised dot pattern on the
# membrane, seen through a wide-angle lens; FoTa's DenseTact data has markers (T3 paper, datasets table).
# Numbers are estimates unless a source is named.
name: densetact
encoder: densetact               # FoTa encoder name
description: DenseTact 2.0, round dome with a dense random dot pattern, wide-angle lens
gel:
  shape: dome                    # Do et al.: hemispherical sensing surface
  outline: ellipse               # round footprint
  dome_radius_mm: 17.0           # estimate
  width_mm: 30.0                 # estimate: footprint diameter
  height_mm: 30.0                # estimate
  thickness_mm: 3.0              # estimate
  E_MPa: 0.3                     # estimate
  nu: 0.48                       # estimate: nearly incompressible silicone
mechanics:
  dx_mm: 0.12                    # choice: 250 x 250 grid
  active_area_mm: [20.0, 20.0]   # estimate: the gantry presses around the dome top
  force_range_N: [0.3, 2.1]      # T3 paper default gantry range
camera:
  resolution: [256, 256]         # estimate: square frames around the round gel
  distance_mm: 24.0              # estimate
  fov_deg: 88.0                  # estimate: wide-angle lens; with k1 the dome fills the frame
  k1: -0.1                       # estimate: barrel distortion of the wide-angle lens
  k2: 0.0                        # estimate
optics:
  leds:                          # estimate: three coloured LEDs around the base of the dome
    - colour: [1.0, 0.35, 0.3]   # red
      intensity: 1.0             # estimate
      position_mm: [-16.0, -9.0, -7.0]
      half_distance_mm: 25.0     # estimate
    - colour: [0.35, 1.0, 0.4]   # green
      intensity: 1.0             # estimate
      position_mm: [16.0, -9.0, -7.0]
      half_distance_mm: 25.0     # estimate
    - colour: [0.35, 0.45, 1.0]  # blue
      intensity: 1.0             # estimate
      position_mm: [0.0, 18.0, -7.0]
      half_distance_mm: 25.0     # estimate
  albedo: [0.85, 0.85, 0.85]     # estimate
  specular: 0.1                  # estimate
  shininess: 10.0                # estimate
  ambient: [0.18, 0.18, 0.18]    # estimate: bright, diffuse interior
  vignetting: 0.3                # estimate
  noise_std: 2.0                 # estimate
  jpeg_quality: 85               # estimate
  housing_colour: [0.0, 0.0, 0.0]
  background: render
markers:
  pitch_mm: 0.9                  # estimate: dense random pattern
  radius_mm: 0.17                # estimate
  jitter: 0.35                   # randomised layout (Do et al.: random pattern for dense tracking)
  seed: 7
  colour: [0.05, 0.05, 0.05]     # black dots
