# The data of the tacsim-pretrained T3-tiny (`make pretrain`): `tacsim generate --plan` of this file.
# Five sensors (the two whose real presses ship with taxim, GelSight R1.5 and Mini, and three FoTa sensors),
# randomised per press sequence, with the indentation uz sampled at every pixel (phase II's dense target):
# the six gantry probes (folder gantry/), spheres of three radii (spheres/), and the Franka protocol (franka/).
# Frames are rendered at a quarter of the sensors' pixels on a coarser mechanics grid: T3 sees 64x64 crops.
seed: 0
entries:
  - sensors: [gelsight_r15, mini_nomarkers, wedge]        # 4:3 landscape cameras
    probe_sets: [6]
    frames: [400]
    randomize: true
    fields: [uz]
    fields_view: image
    fields_format: png16
    set: {camera.resolution: [120, 160], mechanics.dx_mm: 0.118}
    folder: gantry
  - sensors: [gelsight_r15, wedge]
    probe_sets: [[sphere:r=1.5, sphere:r=2, sphere:r=3]]
    frames: [400]
    randomize: true
    fields: [uz]
    fields_view: image
    fields_format: png16
    set: {camera.resolution: [120, 160], mechanics.dx_mm: 0.118}
    folder: spheres
  # The Mini's spheres at the depths of its real presses: the shipped calibration (sensors/calibrate_builtins.py)
  # fits taxim's real Mini presses as 0.12-0.20 mm deep in tacsim's mechanics (0.07-0.17 N); its gantry range
  # (1.5-5 N, the paper's) is 5-8x deeper than anything the real data shows, where the learned shading saturates.
  - sensors: [mini_nomarkers]
    probe_sets: [[sphere:r=1.5, sphere:r=2, sphere:r=3]]
    frames: [400]
    randomize: true
    fields: [uz]
    fields_view: image
    fields_format: png16
    set: {camera.resolution: [120, 160], mechanics.dx_mm: 0.118, mechanics.force_range_N: [0.05, 0.4]}
    folder: spheres
  - sensors: [svelte, digit]                              # portrait cameras
    probe_sets: [6]
    frames: [400]
    randomize: true
    fields: [uz]
    fields_view: image
    fields_format: png16
    set: {camera.resolution: [160, 120], mechanics.dx_mm: 0.14}
    folder: gantry
  - sensors: [svelte, digit]
    probe_sets: [[sphere:r=1.5, sphere:r=2, sphere:r=3]]
    frames: [400]
    randomize: true
    fields: [uz]
    fields_view: image
    fields_format: png16
    set: {camera.resolution: [160, 120], mechanics.dx_mm: 0.14}
    folder: spheres
  - sensors: [mini_nomarkers, wedge]                      # the Franka protocol: 6D pose between fingertips
    protocols: [franka]
    tools: [screwdriver]
    frames: [200]
    steps: 20
    set: {camera.resolution: [120, 160], mechanics.dx_mm: 0.118}
    folder: franka
  # The calibration ball of the two sensors whose real presses ship with taxim, at three times the frames: the
  # real task of bench/bench_transfer.py is contact location on those presses (phase II weights these most).
  # The R1.5's ball at the depths of its real presses (the shipped calibration fits them 1.47-1.88 mm deep; the
  # spec's gantry range, 0.3-2.1 N, presses down to 0.6 mm: prints half the area of any real one).
  - sensors: [gelsight_r15]
    probe_sets: [[sphere:r=2]]
    frames: [1200]
    randomize: true
    set: {camera.resolution: [120, 160], mechanics.dx_mm: 0.118, mechanics.force_range_N: [1.0, 2.5]}
    folder: ball
  - sensors: [mini_nomarkers]
    probe_sets: [[sphere:r=2]]
    frames: [1200]
    randomize: true
    set: {camera.resolution: [120, 160], mechanics.dx_mm: 0.118, mechanics.force_range_N: [0.05, 0.4]}
    folder: ball
