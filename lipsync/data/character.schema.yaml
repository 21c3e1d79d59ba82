$schema: "https://json-schema.org/draft/2020-12/schema"
title: lipsync character
description: >
  A character folder's character.yaml (see lipsync.characters). Paths are relative to the YAML
  file's folder; "${LIPSYNC_DATA}" in a path is the LIPSYNC_DATA environment variable or, when
  unset, the data_root key.
type: object
additionalProperties: false
required: [name]
properties:
  name:
    type: string
    pattern: "^[A-Za-z0-9_.-]+$"
    description: Identifier used in output file names.
  data_root:
    type: string
    description: Folder that ${LIPSYNC_DATA} stands for when the environment variable is unset.
  rest_mesh:
    type: string
    pattern: "\\.(obj|OBJ|ply|PLY)$"
    description: Neutral mesh (OBJ or PLY); its vertex order and faces define the topology.
  meters_per_unit:
    type: number
    exclusiveMinimum: 0
    description: Size of one mesh unit in metres (ICT-FaceKit, in cm, 0.01).
  index_file:
    type: string
    description: JSON file of named vertex id lists (e.g. ICT-FaceKit vertex_indices.json).
  landmarks:
    description: iBUG-68 landmark correspondence, 68 vertex ids in iBUG order.
    $ref: "#/$defs/vertex_set"
  anchors:
    description: Vertices held at their rest position (rigid skull).
    $ref: "#/$defs/vertex_set"
  controls:
    description: Vertices whose targets drive cross-mapping.
    $ref: "#/$defs/vertex_set"
  drafting:
    type: object
    additionalProperties: false
    required: [method]
    properties:
      method:
        enum: [arkit, performer]
      folder:
        type: string
        description: "arkit: folder holding one OBJ per blendshape name, same topology as rest_mesh."
      names:
        type: array
        minItems: 1
        uniqueItems: true
        items: {type: string, pattern: "^[A-Za-z0-9_.-]+$"}
      fit_points:
        type: array
        minItems: 1
        uniqueItems: true
        items: {type: integer, minimum: 0, maximum: 67}
        description: "arkit: iBUG-68 points whose displacements are matched (default 48-67 and 4-12)."
      ridge:
        type: number
        minimum: 0
        description: "arkit: ridge weight relative to the mean squared column norm (default 1e-3)."
      jaw_line_weight:
        type: number
        minimum: 0
        description: "arkit: weight of the jaw-line fit points (iBUG 0-16) against the lips' 1 (default 0.25)."
      subdivisions:
        type: integer
        minimum: 0
        maximum: 3
        description: "performer: midpoint subdivision steps (default 0)."
    allOf:
      - if: {properties: {method: {const: arkit}}}
        then: {required: [folder, names]}
      - if: {properties: {method: {const: performer}}}
        then:
          not:
            anyOf: [{required: [folder]}, {required: [names]}, {required: [fit_points]}]
  sculpts:
    description: >
      Artist-made sculpts: a list (entry i is key-shape i), a mapping key-shape index -> file,
      or a file name template with {index} (e.g. "refined/keyshape_{index:02d}.obj").
    oneOf:
      - type: array
        minItems: 1
        items: {type: string}
      - type: object
        minProperties: 1
        propertyNames: {pattern: "^[0-9]+$"}
        additionalProperties: {type: string}
      - type: string
        pattern: "\\{index"
allOf:
  - if:
      properties: {drafting: {properties: {method: {const: performer}}, required: [method]}}
      required: [drafting]
    then:
      not:
        anyOf: [{required: [rest_mesh]}, {required: [landmarks]}]
    else:
      required: [rest_mesh, meters_per_unit, anchors, controls]
  - if:
      properties: {drafting: {properties: {method: {const: arkit}}, required: [method]}}
      required: [drafting]
    then:
      required: [landmarks]
$defs:
  vertex_set:
    oneOf:
      - type: array
        minItems: 1
        items: {type: integer, minimum: 0}
        description: Vertex ids.
      - type: object
        additionalProperties: false
        required: [key]
        properties:
          key: {type: string, description: "A list in index_file, e.g. idx_to_rigid_verts."}
        description: A named list of vertex ids from index_file.
      - type: object
        additionalProperties: false
        required: [ibug68]
        properties:
          ibug68:
            type: array
            minItems: 1
            uniqueItems: true
            items: {type: integer, minimum: 0, maximum: 67}
        description: The vertices of these iBUG-68 landmarks (needs landmarks).
