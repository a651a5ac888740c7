# Gantry probes, like the T3 paper's six 3D-printed "probes with engraved letters".
# obj_idx = position in this list; `tacsim generate --probes N` takes the first N.
# Units: mm. Probe frame: pressing face (tip) at z = 0 facing -z, body along +z, axis on x = y = 0.
#
# body:     shape: cylinder (diameter, length) | dome (diameter, radius = sphere radius of the tip, length)
#                | pyramid (base, height, tip = side of the flat top, 0 = sharp; length) | box (size: [x, y], length)
# features: applied in order to the pressing face; depth measured vertically from the surface at that point.
#   mode:    engrave (cut `depth` in) | raise (add `depth` onto the face; the raised tops end at z = 0)
#   pattern: text  (text, height = letter height, stroke = line width, spacing = gap / letter width)
#          | dots  (pitch, diameter, layout: hex | square, profile: flat | round = spherical dimples)
#          | lines (pitch, width, angle_deg)      | rings (pitch, width; concentric)
#   optional: margin (kept free along the rim, default 0.4; 0 = run off the rim), rotate_deg and offset: [x, y]
#             (text, lines, rings; dots always fill the face)
# Copy an entry, change it, and point tacsim.probes.load_library() at your file to add probes without code.
probes:
  - name: letters_t3
    description: flat-ended cylinder, the letters "T3" engraved 0.3 mm deep
    body: {shape: cylinder, diameter: 8.0, length: 12.0}
    features:
      - {mode: engrave, pattern: text, text: "T3", height: 4.0, stroke: 0.6, depth: 0.3}
  - name: dimples
    description: flat-ended cylinder with a hexagonal grid of spherical dimples
    body: {shape: cylinder, diameter: 8.0, length: 12.0}
    features:
      - {mode: engrave, pattern: dots, pitch: 1.5, diameter: 0.9, depth: 0.25, layout: hex, profile: round}
  - name: ridges
    description: flat-ended cylinder with parallel raised ridges
    body: {shape: cylinder, diameter: 8.0, length: 12.0}
    features:
      - {mode: raise, pattern: lines, pitch: 1.5, width: 0.6, depth: 0.3, angle_deg: 0, margin: 0.0}
  - name: knurl
    description: flat-ended cylinder with a diamond knurl (two crossed sets of grooves)
    body: {shape: cylinder, diameter: 8.0, length: 12.0}
    features:
      - {mode: engrave, pattern: lines, pitch: 1.0, width: 0.35, depth: 0.2, angle_deg: 45, margin: 0.0}
      - {mode: engrave, pattern: lines, pitch: 1.0, width: 0.35, depth: 0.2, angle_deg: -45, margin: 0.0}
  - name: dome_a
    description: spherical dome tip (sphere radius 6 mm) with a raised letter "A"
    body: {shape: dome, diameter: 8.0, radius: 6.0, length: 12.0}
    features:
      - {mode: raise, pattern: text, text: "A", height: 3.0, stroke: 0.5, depth: 0.2}
  - name: pyramid
    description: square pyramid with a 1 mm flat tip, concentric grooves on its faces
    body: {shape: pyramid, base: 8.0, height: 2.5, tip: 1.0, length: 10.0}
    features:
      - {mode: engrave, pattern: rings, pitch: 1.2, width: 0.35, depth: 0.15, margin: 0.3}
