"""mmpc.model: the robot model every node shares, from one URDF (see CONTRIBUTING.md).

- ``pose``        rotations, Z-Y-X angles, f(R) (eq. 4), SO(3) projection, eq. (16), quaternions
- ``mecanum``     the wheel map H of eq. (2), wheel order front_left, front_right, rear_right, rear_left
- ``variants``    the robot variants ("paper", "pedestal") and their URDF paths
- ``robot``       RobotModel: pinocchio FK, 6x7 geometric Jacobian, limits, all read from the URDF
- ``symbolic``    CasADi SX kinematics built from the same pinocchio model
- ``prediction``  the NMPC prediction model f_mm of eq. (11), with robot.md's corrections
- ``scenarios``   Table 1 with the stored initial configurations (launch_configs/scenarios/)
- ``fk_cli``      ``mmpc fk``

Import the submodules directly (``from mmpc.model.robot import RobotModel``); this package
imports nothing heavy.
"""
