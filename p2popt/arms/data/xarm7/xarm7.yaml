# UFACTORY xArm7: p2popt arm configuration (lengths metres, angles radians).
# The URDF is p2popt's own, written from the published kinematic and actuator facts.
name: xarm7
urdf: xarm7.urdf
base_link: link_base
flange_link: link7            # z points out of the flange
joints: [joint1, joint2, joint3, joint4, joint5, joint6, joint7]
home: [0.0, -0.247, 0.0, 0.909, 0.0, 1.15644, 0.0]
velocity_limit: 3.14159       # rad/s, every joint (180 deg/s, published maximum)
collision: capsules           # every collision <cylinder> of the URDF is a capsule of that radius and segment length
reach:
  origin: link2               # the shoulder (joint 2 axis); fixed relative to the base
  distance: 0.7               # published reach from joint 2 [m]
# flange_T_wrist of a mounted hand (the hand's wrist link on the flange): xyz [m], rpy [rad]
mount: {xyz: [0.0, 0.0, 0.0], rpy: [0.0, 0.0, 0.0]}
servos:                       # position servos as published for simulation
  kp: [1500, 1500, 1000, 1000, 1000, 800, 800]        # N m/rad
  damping: [10, 10, 5, 5, 5, 2, 2]                      # N m s/rad
  force_limit: [50, 50, 30, 30, 30, 20, 20]             # N m
  armature: 0.1                                          # kg m^2
  source: "UFACTORY xArm7 description as published for simulation (MuJoCo Menagerie, BSD-3)"
