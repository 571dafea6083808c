"""The robot model: the KUKA LBR iiwa 14 R820 figures, its MJCF and Pinocchio kinematics."""
