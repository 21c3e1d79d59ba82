# The built-in default character: the actor's own tracked face (mediapipe face mesh, 468
# landmarks, 852 triangles). Rest mesh = neutral key-shape, sculpt k = key-shape k; no artist
# needed. Same as passing the name "performer" instead of this file.
name: performer
drafting:
  method: performer
  subdivisions: 0     # midpoint subdivision steps (each splits every triangle in four)
# Refined sculpts (e.g. from the sculpt request folder), optional:
# sculpts: {3: refined/keyshape_03.obj}
