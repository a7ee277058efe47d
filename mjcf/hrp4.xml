<!--
  HRP-4 walking model for hrp4_mjx (MJX).

  Written for this project from the kinematic and inertial figures of the HRP-4
  reference model (link offsets, masses, inertias, joint axes, ranges, torque
  limits). Differences from the reference, all deliberate:
  * 24 actuated joints (legs 2x6, chest 2, neck 2, arms 2x4). Jointless child links
    (wrist, hand, fingers; the ankle's foot link) are lumped into their parent body
    with their combined mass, CoM and inertia, so the tree has 25 bodies, not 56:
    fewer bodies = cheaper kinematics in every batched tick.
  * The reference's placeholder sole bodies (1 kg, 1 kg*m^2 each) are gone: the sole
    is a site on the foot body; the sole box geom carries no mass.
  * Primitive geometry only. The two sole boxes (0.25 x 0.13 x 0.05 m) are the only
    geoms that collide, and only with the floor (contype 1 / conaffinity 0 against a
    floor of conaffinity 1), so MJX runs exactly two box-plane collision tests.
  * Torque actuators (motor, gear 1) on every joint, clamped to the reference limits.
  * Joint armature 0.1 kg*m^2: the reflected rotor inertia of geared joints, which the
    reference figures do not give. It is needed: with the light feet of this model
    (the reference's 1 kg*m^2 placeholder sole inertia removed), explicit Euler at
    dt = 0.01 s goes unstable at the first touch-down under inverse-dynamics torques
    (measured: the robot blows up ~5 ticks after the first landing without armature,
    walks with it). The ID reads the mass matrix from MJX, so it includes the
    armature: the controller's model and the simulated robot agree.
-->
<mujoco model="hrp4">
  <compiler angle="radian" autolimits="true"/>

  <!--
    Physics options (why): dt 0.01 s = one physics step per 100 Hz control tick, as the
    reference controller runs. Newton with 4 iterations / 8 line-search iterations: with
    two flat boxes in contact the constraint problem is small and well conditioned, and
    Newton converges in a few iterations. Measured on the full 'straight' walk
    (2200 ticks): 4/8 against the default 100/50 moves the CoM by at most 0.44 mm and
    the soles by at most 1.7 mm; raw mjx.step is ~3x faster at 4/8 (DESIGN.md figures). Pyramidal cones keep the constraint
    count low (4 rows per contact point). Euler damping is off because there is no
    joint damping to integrate implicitly.
  -->
  <option timestep="0.01" iterations="4" ls_iterations="8" solver="Newton" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <default class="hrp4">
      <joint limited="true" damping="0" armature="0.1"/>
      <motor ctrllimited="true"/>
      <default class="visual">
        <geom type="capsule" contype="0" conaffinity="0" group="1" density="0" rgba="0.75 0.75 0.8 1"/>
      </default>
      <default class="sole">
        <geom type="box" size="0.125 0.065 0.025" contype="1" conaffinity="0" condim="3"
              friction="1.0 0.005 0.0001" density="0" group="2" rgba="0.25 0.3 0.35 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" pos="0 0 0.8" childclass="hrp4">
      <inertial pos="-0.0215609 0.00145914 0.141115" quat="0.679895 0.700163 -0.154963 0.1533" mass="6.93472" diaginertia="0.05846 0.0546 0.0284989"/>
      <freejoint name="root"/>
      <geom class="visual" type="box" size="0.07 0.11 0.06" pos="-0.01 0 0.07"/>
      <site name="base" pos="0 0 0" size="0.01"/>

      <!-- right leg -->
      <body name="R_HIP_Y_LINK" pos="0 -0.0875 0">
        <inertial pos="-0.0166766 2e-08 0.0499313" quat="0.654354 0.26748 0.267412 0.654802" mass="1.1356" diaginertia="0.00231285 0.00199163 0.00102012"/>
        <joint name="R_HIP_Y" axis="0 0 1" range="-0.785398 0.785398" actuatorfrcrange="-41.65 41.65"/>
        <body name="R_HIP_R_LINK">
          <inertial pos="-0.00431692 0.00595121 -0.00052352" quat="0.522378 0.473936 -0.521312 0.480353" mass="0.584941" diaginertia="0.000617652 0.000466098 0.00029667"/>
          <joint name="R_HIP_R" axis="1 0 0" range="-0.436332 0.436332" actuatorfrcrange="-224.91 224.91"/>
          <body name="R_HIP_P_LINK">
            <inertial pos="0.00401404 0.0153028 -0.188517" quat="0.999531 0.0237026 -0.0114209 0.0156564" mass="2.0648" diaginertia="0.0316193 0.0307656 0.00267836"/>
            <joint name="R_HIP_P" axis="0 1 0" range="-1.3439 0.418879" actuatorfrcrange="-114.95 114.95"/>
            <geom class="visual" fromto="0 0 0 0 0.01905 -0.358" size="0.045"/>
            <body name="R_KNEE_P_LINK" pos="0 0.01905 -0.358">
              <inertial pos="-0.0112211 -0.00133701 -0.152529" quat="0.699208 0.0305463 0.0291498 0.713671" mass="2.08123" diaginertia="0.0194411 0.0191278 0.00177305"/>
              <joint name="R_KNEE_P" axis="0 1 0" range="0.0122173 2.17643" actuatorfrcrange="-242.76 242.76"/>
              <geom class="visual" fromto="0 0 0 0 0 -0.341151" size="0.04"/>
              <body name="R_ANKLE_P_LINK" pos="0 0 -0.341151">
                <inertial pos="-0.00368911 -0.00015844 0.00129883" quat="-0.00210483 0.701988 -0.000553467 0.712185" mass="0.267847" diaginertia="0.000173149 0.00015522 8.09205e-05"/>
                <joint name="R_ANKLE_P" axis="0 1 0" range="-0.989602 0.267035" actuatorfrcrange="-163.41 163.41"/>
                <!-- foot: ankle-roll link + foot link lumped -->
                <body name="R_FOOT">
                  <inertial pos="0.00313026 -0.00506513 -0.0604798" quat="0.994151 0.0769396 0.0688448 -0.0316807" mass="1.30119" diaginertia="0.00247745 0.0039707 0.00469147"/>
                  <joint name="R_ANKLE_R" axis="1 0 0" range="-0.593412 0.593412" actuatorfrcrange="-42.07 42.07"/>
                  <geom class="visual" fromto="0 0 0 0 -0.01 -0.07" size="0.03"/>
                  <geom name="r_sole" class="sole" pos="0 -0.01 -0.068"/>
                  <site name="r_sole" pos="0 0 -0.093" size="0.01"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- left leg -->
      <body name="L_HIP_Y_LINK" pos="0 0.0875 0">
        <inertial pos="-0.0166766 2e-08 0.0499313" quat="0.654354 0.26748 0.267412 0.654802" mass="1.1356" diaginertia="0.00231285 0.00199163 0.00102012"/>
        <joint name="L_HIP_Y" axis="0 0 1" range="-0.785398 0.785398" actuatorfrcrange="-41.65 41.65"/>
        <body name="L_HIP_R_LINK">
          <inertial pos="-0.00431692 0.00595121 -0.00052352" quat="0.522378 0.473936 -0.521312 0.480353" mass="0.584941" diaginertia="0.000617652 0.000466098 0.00029667"/>
          <joint name="L_HIP_R" axis="1 0 0" range="-0.436332 0.436332" actuatorfrcrange="-224.91 224.91"/>
          <body name="L_HIP_P_LINK">
            <inertial pos="0.00400906 -0.00541624 -0.188276" quat="0.998626 -0.0455094 -0.0100181 0.023975" mass="2.06366" diaginertia="0.03176 0.0309151 0.00267041"/>
            <joint name="L_HIP_P" axis="0 1 0" range="-1.3439 0.418879" actuatorfrcrange="-114.95 114.95"/>
            <geom class="visual" fromto="0 0 0 0 -0.01905 -0.358" size="0.045"/>
            <body name="L_KNEE_P_LINK" pos="0 -0.01905 -0.358">
              <inertial pos="-0.0112211 -0.00133701 -0.152529" quat="0.699208 0.0305463 0.0291498 0.713671" mass="2.08123" diaginertia="0.0194411 0.0191278 0.00177305"/>
              <joint name="L_KNEE_P" axis="0 1 0" range="0.0122173 2.17643" actuatorfrcrange="-242.76 242.76"/>
              <geom class="visual" fromto="0 0 0 0 0 -0.341151" size="0.04"/>
              <body name="L_ANKLE_P_LINK" pos="0 0 -0.341151">
                <inertial pos="-0.00368911 -0.00015844 0.00129883" quat="-0.00210483 0.701988 -0.000553467 0.712185" mass="0.267847" diaginertia="0.000173149 0.00015522 8.09205e-05"/>
                <joint name="L_ANKLE_P" axis="0 1 0" range="-0.989602 0.267035" actuatorfrcrange="-163.41 163.41"/>
                <body name="L_FOOT">
                  <inertial pos="0.00313026 0.00506513 -0.0604798" quat="0.994151 -0.0769396 0.0688448 0.0316807" mass="1.30119" diaginertia="0.00247745 0.0039707 0.00469147"/>
                  <joint name="L_ANKLE_R" axis="1 0 0" range="-0.593412 0.593412" actuatorfrcrange="-42.07 42.07"/>
                  <geom class="visual" fromto="0 0 0 0 0.01 -0.07" size="0.03"/>
                  <geom name="l_sole" class="sole" pos="0 0.01 -0.068"/>
                  <site name="l_sole" pos="0 0 -0.093" size="0.01"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- chest, torso, head, arms -->
      <body name="CHEST_P_LINK" pos="0.01 0 0.197">
        <inertial pos="-0.00442006 0.00280574 0.0366487" quat="0.668689 0.0456104 -0.0367808 0.74123" mass="1.24072" diaginertia="0.00267806 0.00250078 0.0015304"/>
        <joint name="CHEST_P" axis="0 1 0" range="-0.20944 0.523599" actuatorfrcrange="-114.95 114.95"/>
        <body name="torso">
          <inertial pos="-0.0286885 -0.00245957 0.204007" quat="0.993248 -0.00471217 -0.11577 -0.00580556" mass="6.67348" diaginertia="0.06798 0.05509 0.04121"/>
          <joint name="CHEST_Y" axis="0 0 1" range="-0.610865 0.610865" actuatorfrcrange="-107.1 107.1"/>
          <geom class="visual" type="box" size="0.09 0.13 0.14" pos="-0.03 0 0.2"/>
          <site name="torso" pos="0 0 0" size="0.01"/>
          <body name="NECK_Y_LINK" pos="-0.04 0 0.434">
            <inertial pos="-0.0114244 0.00157484 -0.0213489" quat="0.700352 -0.126092 -0.0929807 0.696392" mass="0.412148" diaginertia="0.000689864 0.000633715 0.000381611"/>
            <joint name="NECK_Y" axis="0 0 1" range="-1.22173 1.22173" actuatorfrcrange="-12.4 12.4"/>
            <body name="NECK_P_LINK">
              <inertial pos="0.00532833 -0.00053047 0.0176936" quat="-0.00793199 0.744082 -0.00715406 0.668003" mass="0.222975" diaginertia="0.00100705 0.000932828 0.000695241"/>
              <joint name="NECK_P" axis="0 1 0" range="-0.523599 0.436332" actuatorfrcrange="-12.4 12.4"/>
              <geom class="visual" type="sphere" size="0.09" pos="0.01 0 0.08"/>
            </body>
          </body>
          <body name="R_SHOULDER_P_LINK" pos="-0.04 -0.17 0.285">
            <inertial pos="0.00141599 0.0425757 0.00031503" quat="0.454902 0.45098 -0.549671 0.53623" mass="0.420491" diaginertia="0.000445158 0.00044201 0.000141692"/>
            <joint name="R_SHOULDER_P" axis="0 1 0" range="-2.56563 1.0472" actuatorfrcrange="-214.2 214.2"/>
            <body name="R_SHOULDER_R_LINK">
              <inertial pos="0.00019752 -0.00272557 -0.0419114" quat="0.658352 0.0826395 0.0473277 0.746662" mass="0.520709" diaginertia="0.000720121 0.000637425 0.000285604"/>
              <joint name="R_SHOULDER_R" axis="1 0 0" range="-1.55334 0.174533" actuatorfrcrange="-60.6 60.6"/>
              <body name="R_SHOULDER_Y_LINK">
                <inertial pos="-0.00273859 -0.00036268 -0.174266" quat="0.827526 -0.00551118 0.00909172 0.561327" mass="1.0874" diaginertia="0.00556906 0.00553229 0.000716216"/>
                <joint name="R_SHOULDER_Y" axis="0 0 1" range="-1.6057 1.6057" actuatorfrcrange="-63.82 63.82"/>
                <geom class="visual" fromto="0 0 0 0 0 -0.283" size="0.035"/>
                <!-- forearm: elbow link + wrist, hand and finger links lumped -->
                <body name="R_ELBOW_P_LINK" pos="0 0 -0.283">
                  <inertial pos="-0.00572677 -0.00101738 -0.186444" quat="0.541328 0.480609 0.507558 -0.467294" mass="1.82178" diaginertia="0.00118502 0.0213297 0.0217646"/>
                  <joint name="R_ELBOW_P" axis="0 1 0" range="-2.14675 0.0349066" actuatorfrcrange="-46.99 46.99"/>
                  <geom class="visual" fromto="0 0 0 0 0 -0.3" size="0.03"/>
                </body>
              </body>
            </body>
          </body>
          <body name="L_SHOULDER_P_LINK" pos="-0.04 0.17 0.285">
            <inertial pos="0.00141599 -0.0425757 -0.00031503" quat="0.53623 0.549671 -0.45098 0.454902" mass="0.420491" diaginertia="0.000445158 0.00044201 0.000141692"/>
            <joint name="L_SHOULDER_P" axis="0 1 0" range="-2.56563 1.0472" actuatorfrcrange="-214.2 214.2"/>
            <body name="L_SHOULDER_R_LINK">
              <inertial pos="0.00019752 -8.916e-05 -0.0419114" quat="0.699054 0.0425273 0.0904159 0.708054" mass="0.520709" diaginertia="0.000720155 0.000642653 0.000288061"/>
              <joint name="L_SHOULDER_R" axis="1 0 0" range="-0.174533 1.55334" actuatorfrcrange="-60.6 60.6"/>
              <body name="L_SHOULDER_Y_LINK">
                <inertial pos="-0.00273859 -0.00036268 -0.174266" quat="0.827526 -0.00551118 0.00909172 0.561327" mass="1.0874" diaginertia="0.00556906 0.00553229 0.000716216"/>
                <joint name="L_SHOULDER_Y" axis="0 0 1" range="-1.6057 1.6057" actuatorfrcrange="-63.82 63.82"/>
                <geom class="visual" fromto="0 0 0 0 0 -0.283" size="0.035"/>
                <body name="L_ELBOW_P_LINK" pos="0 0 -0.283">
                  <inertial pos="-0.00617573 0.00138036 -0.186444" quat="0.477657 0.543638 0.462304 -0.512422" mass="1.82178" diaginertia="0.00117795 0.0213256 0.0217529"/>
                  <joint name="L_ELBOW_P" axis="0 1 0" range="-2.14675 0.0349066" actuatorfrcrange="-46.99 46.99"/>
                  <geom class="visual" fromto="0 0 0 0 0 -0.3" size="0.03"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- torque actuators, in joint order (legs R, L; chest; neck; arms R, L) -->
  <actuator>
    <motor name="R_HIP_Y" joint="R_HIP_Y" ctrlrange="-41.65 41.65"/>
    <motor name="R_HIP_R" joint="R_HIP_R" ctrlrange="-224.91 224.91"/>
    <motor name="R_HIP_P" joint="R_HIP_P" ctrlrange="-114.95 114.95"/>
    <motor name="R_KNEE_P" joint="R_KNEE_P" ctrlrange="-242.76 242.76"/>
    <motor name="R_ANKLE_P" joint="R_ANKLE_P" ctrlrange="-163.41 163.41"/>
    <motor name="R_ANKLE_R" joint="R_ANKLE_R" ctrlrange="-42.07 42.07"/>
    <motor name="L_HIP_Y" joint="L_HIP_Y" ctrlrange="-41.65 41.65"/>
    <motor name="L_HIP_R" joint="L_HIP_R" ctrlrange="-224.91 224.91"/>
    <motor name="L_HIP_P" joint="L_HIP_P" ctrlrange="-114.95 114.95"/>
    <motor name="L_KNEE_P" joint="L_KNEE_P" ctrlrange="-242.76 242.76"/>
    <motor name="L_ANKLE_P" joint="L_ANKLE_P" ctrlrange="-163.41 163.41"/>
    <motor name="L_ANKLE_R" joint="L_ANKLE_R" ctrlrange="-42.07 42.07"/>
    <motor name="CHEST_P" joint="CHEST_P" ctrlrange="-114.95 114.95"/>
    <motor name="CHEST_Y" joint="CHEST_Y" ctrlrange="-107.1 107.1"/>
    <motor name="NECK_Y" joint="NECK_Y" ctrlrange="-12.4 12.4"/>
    <motor name="NECK_P" joint="NECK_P" ctrlrange="-12.4 12.4"/>
    <motor name="R_SHOULDER_P" joint="R_SHOULDER_P" ctrlrange="-214.2 214.2"/>
    <motor name="R_SHOULDER_R" joint="R_SHOULDER_R" ctrlrange="-60.6 60.6"/>
    <motor name="R_SHOULDER_Y" joint="R_SHOULDER_Y" ctrlrange="-63.82 63.82"/>
    <motor name="R_ELBOW_P" joint="R_ELBOW_P" ctrlrange="-46.99 46.99"/>
    <motor name="L_SHOULDER_P" joint="L_SHOULDER_P" ctrlrange="-214.2 214.2"/>
    <motor name="L_SHOULDER_R" joint="L_SHOULDER_R" ctrlrange="-60.6 60.6"/>
    <motor name="L_SHOULDER_Y" joint="L_SHOULDER_Y" ctrlrange="-63.82 63.82"/>
    <motor name="L_ELBOW_P" joint="L_ELBOW_P" ctrlrange="-46.99 46.99"/>
  </actuator>
</mujoco>
