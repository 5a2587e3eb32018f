# Hand configuration of the test gripper (pads on the pad faces, normals facing each other).
name: pinch_gripper
urdf: pinch_gripper.urdf
wrist_frame: palm
fingers:
  thumb:
    tip_link: thumb_tip
    joints: [thumb_slide]
    pads:
      - {point: [0.0, 0.0, 0.0], normal: [0.0, 1.0, 0.0]}
  index:
    tip_link: index_tip
    joints: [index_slide]
    pads:
      - {point: [0.0, 0.0, 0.0], normal: [0.0, -1.0, 0.0]}
postures:
  open: {thumb_slide: 0.0, index_slide: 0.0}
  pinch: {thumb_slide: 0.03, index_slide: 0.03}
