# Tool objects for the Franka protocol, at real scale, like the T3 paper's in-house object set.
# obj_idx = position in this list. Units: mm.
# Object frame: origin at the grasp point (the middle of the part the gripper closes on); the jaws close
# along y (the gels touch the faces facing +y / -y), the fingers come down from +z, the object extends along x.
#
# parts: the object is the union of the parts, minus the parts marked `cut: true`. Each part has `at: [x, y, z]`
# (its centre) and a shape:
#   box (size: [x, y, z]) | sphere (radius) | cylinder (radius, length, axis: x|y|z)
#   | cone (radius0 at -length/2, radius1 at +length/2, length, axis)
#   | profile: a 2D outline extruded `thickness` (centred): plane xy (outline in x, y; extruded along z),
#     xz (outline in x, z; along y) or yz (outline in y, z; along x); `add` / `cut` lists of
#     {circle: [cx, cy, r]}, {rect: [cx, cy, w, h]}, {polygon: [[x, y], ...]}; `round` rounds the corners.
tools:
  - name: screwdriver
    description: fluted handle, 6 mm shaft, flat blade
    parts:
      - {shape: cylinder, radius: 13.0, length: 95.0, axis: x, at: [0, 0, 0]}
      - {shape: cylinder, radius: 14.0, length: 6.0, axis: x, at: [-47.5, 0, 0]}
      - {shape: cone, radius0: 13.0, radius1: 4.0, length: 10.0, axis: x, at: [52.5, 0, 0]}
      - {shape: cylinder, radius: 3.0, length: 75.0, axis: x, at: [95.0, 0, 0]}
      - {shape: box, size: [10.0, 1.2, 6.0], at: [136.0, 0, 0]}
      - {shape: box, size: [80.0, 3.0, 3.0], at: [0, 13.0, 0], cut: true}
      - {shape: box, size: [80.0, 3.0, 3.0], at: [0, -13.0, 0], cut: true}
      - {shape: box, size: [80.0, 3.0, 3.0], at: [0, 0, 13.0], cut: true}
      - {shape: box, size: [80.0, 3.0, 3.0], at: [0, 0, -13.0], cut: true}
  - name: plier_handle
    description: the two handles of a pair of pliers with the joint and jaws
    parts:
      - shape: profile
        plane: xy
        thickness: 10.0
        round: 1.5
        add:
          - {polygon: [[-75, 5], [65, 3], [65, 11], [-75, 19]]}
          - {polygon: [[-75, -5], [65, -3], [65, -11], [-75, -19]]}
          - {circle: [72, 0, 13]}
          - {polygon: [[72, -8], [118, -2.5], [118, 2.5], [72, 8]]}
  - name: tape_measure
    description: tape measure case with a lock button boss and the tape's hook
    parts:
      - shape: profile
        plane: xz
        thickness: 30.0
        round: 8.0
        add: [{rect: [0, 0, 66, 66]}]
      - {shape: cylinder, radius: 15.0, length: 32.0, axis: y, at: [0, 0, 0]}
      - {shape: box, size: [12.0, 20.0, 3.0], at: [38.0, 0, -31.5]}
      - {shape: box, size: [2.0, 20.0, 8.0], at: [43.0, 0, -29.0]}
  - name: key
    description: flat key with a bow, a hole and a toothed blade
    parts:
      - shape: profile
        plane: xz
        thickness: 2.4
        round: 0.6
        add:
          - {circle: [0, 0, 14]}
          - {rect: [15, 0, 8, 14]}
          - {rect: [40, 0, 50, 8]}
        cut:
          - {circle: [-6, 0, 3.5]}
          - {polygon: [[26, -4.1], [29, -1.5], [32, -4.1]]}
          - {polygon: [[34, -4.1], [37, -0.8], [40, -4.1]]}
          - {polygon: [[43, -4.1], [46, -2.0], [49, -4.1]]}
          - {polygon: [[52, -4.1], [55, -1.2], [58, -4.1]]}
          - {polygon: [[61, -4.1], [66, -4.1], [66, 1.0]]}
  - name: folding_knife
    description: closed folding knife, handle with pivot and thumb stud
    parts:
      - shape: profile
        plane: xz
        thickness: 13.0
        round: 3.0
        add: [{polygon: [[-58, 3], [-50, 9], [50, 8], [53, -4], [45, -10], [-55, -9]]}]
      - {shape: cylinder, radius: 5.0, length: 14.0, axis: y, at: [42.0, 0, 0]}
      - {shape: cylinder, radius: 2.0, length: 17.0, axis: y, at: [30.0, 0, 6.0]}
  - name: clamp
    description: C-clamp frame with its screw and pad
    parts:
      - shape: profile
        plane: xz
        thickness: 12.0
        round: 2.0
        add:
          - {rect: [0, 0, 14, 80]}
          - {rect: [26, 34, 52, 12]}
          - {rect: [26, -34, 52, 12]}
      - {shape: cylinder, radius: 4.0, length: 70.0, axis: z, at: [45.0, 0, -25.0]}
      - {shape: cylinder, radius: 8.0, length: 4.0, axis: z, at: [45.0, 0, 10.0]}
      - {shape: box, size: [40.0, 6.0, 6.0], at: [45.0, 0, -60.0]}
  - name: wrench
    description: combination wrench, open end and ring end
    parts:
      - shape: profile
        plane: xz
        thickness: 6.0
        round: 1.5
        add:
          - {rect: [0, 0, 110, 14]}
          - {circle: [62, 0, 16]}
          - {circle: [-62, 0, 14]}
        cut:
          - {rect: [74, 0, 26, 12]}
          - {circle: [-62, 0, 7.5]}
  - name: puzzle_piece
    description: wooden jigsaw piece with two knobs and two sockets
    parts:
      - shape: profile
        plane: xz
        thickness: 10.0
        round: 1.0
        add:
          - {rect: [0, 0, 40, 40]}
          - {circle: [26, 0, 7]}
          - {circle: [0, 26, 7]}
        cut:
          - {circle: [-15, 0, 7]}
          - {circle: [0, -15, 7]}
  - name: wire_stripper
    description: wire stripper handles and a jaw with gauge notches
    parts:
      - shape: profile
        plane: xy
        thickness: 9.0
        round: 1.5
        add:
          - {polygon: [[-80, 4], [60, 3], [60, 10], [-80, 17]]}
          - {polygon: [[-80, -4], [60, -3], [60, -10], [-80, -17]]}
          - {circle: [68, 0, 12]}
          - {rect: [100, 0, 56, 14]}
        cut:
          - {circle: [90, 7, 1.2]}
          - {circle: [100, 7, 1.6]}
          - {circle: [110, 7, 2.0]}
          - {circle: [120, 7, 2.4]}
  - name: box
    description: rectangular box
    parts:
      - {shape: box, size: [50.0, 40.0, 60.0], at: [0, 0, 0]}
  - name: punch
    description: centre punch with two grip flats and a conical tip
    parts:
      - {shape: cylinder, radius: 5.0, length: 90.0, axis: x, at: [0, 0, 0]}
      - {shape: cylinder, radius: 6.0, length: 8.0, axis: x, at: [-49.0, 0, 0]}
      - {shape: cone, radius0: 5.0, radius1: 1.0, length: 20.0, axis: x, at: [55.0, 0, 0]}
      - {shape: cone, radius0: 1.0, radius1: 0.3, length: 5.0, axis: x, at: [67.5, 0, 0]}
      - {shape: box, size: [60.0, 1.0, 12.0], at: [0, 5.2, 0], cut: true}
      - {shape: box, size: [60.0, 1.0, 12.0], at: [0, -5.2, 0], cut: true}
