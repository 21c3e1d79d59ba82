$schema: "https://json-schema.org/draft/2020-12/schema"
description: one row of the training sheet (relative paths are relative to the sheet's folder)
type: object
properties:
  clip:
    type: string
    pattern: "^[A-Za-z0-9_.-]+$"
  video:
    type: string
    minLength: 1
  transcript:
    type: string
  alignment:
    type: string
required: [clip, video]
