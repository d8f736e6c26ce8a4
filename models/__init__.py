"""Robot and human models: URDF and capsule data, kinematics on Pinocchio, capsule distance on Coal."""
