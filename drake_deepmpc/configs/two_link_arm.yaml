# A 2-link planar arm at 100 Hz, as a new user would write one: two 1 kg,
# 0.5 m links hanging from a shoulder, both joints driven (effort limits 25
# and 12 N·m), its URDF below. The arm moves from hanging down to a
# set-point, holds it for 200 samples, then moves to a second one and holds
# that (400 samples, 4 s). The model is the URDF's own plant; the simulated
# plant's second link carries a payload (1.5× its mass) and both joints
# have friction. The controller is ControllerConfig()'s defaults: nothing in
# the `controller` section but what the scenario needs.
steps: 400
model: !DrakeRobotConfig
  file: |
    <?xml version="1.0"?>
    <robot name="two_link_arm">
      <link name="upper_link">
        <inertial>
          <origin xyz="0 0 -0.25"/>
          <mass value="1.0"/>
          <inertia ixx="0.0208" ixy="0" ixz="0" iyy="0.0208" iyz="0" izz="0.0001"/>
        </inertial>
      </link>
      <link name="lower_link">
        <inertial>
          <origin xyz="0 0 -0.25"/>
          <mass value="1.0"/>
          <inertia ixx="0.0208" ixy="0" ixz="0" iyy="0.0208" iyz="0" izz="0.0001"/>
        </inertial>
      </link>
      <joint name="shoulder" type="continuous">
        <parent link="world"/>
        <child link="upper_link"/>
        <axis xyz="0 1 0"/>
        <limit effort="25" velocity="10"/>
      </joint>
      <joint name="elbow" type="continuous">
        <parent link="upper_link"/>
        <child link="lower_link"/>
        <origin xyz="0 0 -0.5"/>
        <axis xyz="0 1 0"/>
        <limit effort="12" velocity="10"/>
      </joint>
      <transmission type="SimpleTransmission" name="shoulder_transmission">
        <actuator name="shoulder"/>
        <joint name="shoulder"/>
        <mechanicalReduction>1</mechanicalReduction>
      </transmission>
      <transmission type="SimpleTransmission" name="elbow_transmission">
        <actuator name="elbow"/>
        <joint name="elbow"/>
        <mechanicalReduction>1</mechanicalReduction>
      </transmission>
    </robot>
  time_step: 0.01
  # x = [q_shoulder, q_elbow, v_shoulder, v_elbow], q = 0 hanging down.
  initial_state: [0.0, 0.0, 0.0, 0.0]
  state_setpoint: [0.6, 0.4, 0.0, 0.0]
  state_lower: [-1.5, -1.5, -6.0, -6.0]
  state_upper: [1.5, 1.5, 6.0, 6.0]
  effort_limits: [25.0, 12.0]
  actuator_effects:
    viscous_friction: [0.3, 0.2]
    coulomb_friction: [0.5, 0.3]
  link_mass_scale: {lower_link: 1.5}
# Held for 200 samples (2 s), then changed: the governor re-plans to it.
targets:
  - {time: 2.0, setpoint: [1.0, -0.3, 0.0, 0.0]}
authority_estimation:
  initial_state_spread: [0.05, 0.05, 0.1, 0.1]
