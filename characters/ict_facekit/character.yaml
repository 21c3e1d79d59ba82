# ICT-FaceKit generic neutral head (26,719 vertices, quads, cm) with its 29 ARKit-style
# jaw/mouth/cheek blendshapes. The data are read from the shared data folder, never copied
# here: ${LIPSYNC_DATA} is the LIPSYNC_DATA environment variable, else data_root (relative to
# this file: ../shared/data beside the repository).
name: ict_facekit
data_root: ../../../shared/data
rest_mesh: ${LIPSYNC_DATA}/ict_facekit/FaceXModel/generic_neutral_mesh.obj
meters_per_unit: 0.01
index_file: ${LIPSYNC_DATA}/ict_facekit/FaceXModel/vertex_indices.json
landmarks: {key: idx_to_landmark_verts}
anchors: {key: idx_to_rigid_verts}
# lips (iBUG 48-67) and the lower jaw line (4-12)
controls: {ibug68: [4, 5, 6, 7, 8, 9, 10, 11, 12, 48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58,
                    59, 60, 61, 62, 63, 64, 65, 66, 67]}
drafting:
  method: arkit
  folder: ${LIPSYNC_DATA}/ict_facekit/FaceXModel
  names: [jawOpen, jawForward, jawLeft, jawRight, mouthClose, mouthFunnel, mouthPucker,
          mouthLeft, mouthRight, mouthSmile_L, mouthSmile_R, mouthFrown_L, mouthFrown_R,
          mouthDimple_L, mouthDimple_R, mouthStretch_L, mouthStretch_R, mouthRollLower,
          mouthRollUpper, mouthShrugLower, mouthShrugUpper, mouthPress_L, mouthPress_R,
          mouthLowerDown_L, mouthLowerDown_R, mouthUpperUp_L, mouthUpperUp_R, cheekPuff_L,
          cheekPuff_R]
# Refined sculpts from the artist, e.g.:
# sculpts: {3: refined/keyshape_03.obj}
