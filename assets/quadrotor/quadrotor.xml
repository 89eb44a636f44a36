<!-- toa5g X-quadrotor, ~1 kg class. Provenance of every number: README.md in this folder. -->
<mujoco model="toa5g_quadrotor">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <default class="quadrotor">
      <geom contype="0" conaffinity="0" group="2"/>
      <default class="rotor">
        <geom type="cylinder" size="0.115 0.004" mass="0" rgba="0.2 0.2 0.2 0.35"/>
      </default>
      <default class="motor">
        <geom type="cylinder" size="0.014 0.015" mass="0.06" rgba="0.15 0.15 0.15 1"/>
      </default>
      <default class="arm">
        <geom type="capsule" size="0.008" mass="0.02" rgba="0.3 0.3 0.3 1"/>
      </default>
      <default class="thrust">
        <!-- ctrl is the commanded rotor thrust [N]; gear[5] is the reaction (yaw) torque per newton [m].
             The thrust follows the command through a first-order motor lag (time constant dynprm[0] [s],
             integrated exactly every step; actearly: a step already uses its own updated thrust). -->
        <general ctrlrange="0 6.5" gear="0 0 1 0 0 0.016" dyntype="filterexact" dynprm="0.02" actearly="true"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="quadrotor" pos="0 0 1" childclass="quadrotor">
      <freejoint name="root"/>
      <!-- Central hub: flight controller, battery and electronics. -->
      <geom name="hub" type="box" size="0.07 0.07 0.03" mass="0.68" rgba="0.85 0.35 0.1 1"/>
      <geom name="arm_fr" class="arm" fromto="0 0 0  0.12021 -0.12021 0"/>
      <geom name="arm_fl" class="arm" fromto="0 0 0  0.12021  0.12021 0"/>
      <geom name="arm_rl" class="arm" fromto="0 0 0 -0.12021  0.12021 0"/>
      <geom name="arm_rr" class="arm" fromto="0 0 0 -0.12021 -0.12021 0"/>
      <geom name="motor_fr" class="motor" pos=" 0.12021 -0.12021 0.01"/>
      <geom name="motor_fl" class="motor" pos=" 0.12021  0.12021 0.01"/>
      <geom name="motor_rl" class="motor" pos="-0.12021  0.12021 0.01"/>
      <geom name="motor_rr" class="motor" pos="-0.12021 -0.12021 0.01"/>
      <geom name="rotor_fr" class="rotor" pos=" 0.12021 -0.12021 0.03"/>
      <geom name="rotor_fl" class="rotor" pos=" 0.12021  0.12021 0.03"/>
      <geom name="rotor_rl" class="rotor" pos="-0.12021  0.12021 0.03"/>
      <geom name="rotor_rr" class="rotor" pos="-0.12021 -0.12021 0.03"/>
      <site name="imu" pos="0 0 0" size="0.01" rgba="0 1 0 1"/>
      <site name="thrust_fr" pos=" 0.12021 -0.12021 0.03" size="0.005"/>
      <site name="thrust_fl" pos=" 0.12021  0.12021 0.03" size="0.005"/>
      <site name="thrust_rl" pos="-0.12021  0.12021 0.03" size="0.005"/>
      <site name="thrust_rr" pos="-0.12021 -0.12021 0.03" size="0.005"/>
    </body>
  </worldbody>

  <actuator>
    <!-- Diagonal pairs spin the same way: FR/RL counter-clockwise (reaction torque -z),
         FL/RR clockwise (+z), so a roll or pitch command leaves the yaw torque at zero. -->
    <general name="thrust_fr" class="thrust" site="thrust_fr" gear="0 0 1 0 0 -0.016"/>
    <general name="thrust_fl" class="thrust" site="thrust_fl" gear="0 0 1 0 0  0.016"/>
    <general name="thrust_rl" class="thrust" site="thrust_rl" gear="0 0 1 0 0 -0.016"/>
    <general name="thrust_rr" class="thrust" site="thrust_rr" gear="0 0 1 0 0  0.016"/>
  </actuator>

  <sensor>
    <gyro name="gyro" site="imu"/>
    <accelerometer name="accelerometer" site="imu"/>
    <framepos name="imu_pos" objtype="site" objname="imu"/>
    <framequat name="imu_quat" objtype="site" objname="imu"/>
  </sensor>
</mujoco>
