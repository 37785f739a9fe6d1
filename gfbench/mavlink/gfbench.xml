<?xml version="1.0"?>
<!-- gfbench's MAVLink 2 dialect: the bench's own streams, beside common.xml's HIL messages.
     Every message carries the sim time t_s (s, double: exact, unlike a rounded time_usec
     for IMU rates that are not a whole number of microseconds) and seq, a per-stream
     sequence number counting from 0, so receivers detect lost or reordered messages.
     Values the filter needs bit-exact (accelerometer outputs, the nav solution, its sigmas
     and innovations) are doubles: float32 would cost 0.1 ug on an accelerometer, enough
     to ruin the attitude of a gyro-free INS. Ids 54000-54005 are used by no dialect that
     pymavlink ships. Frames and units follow the nav package conventions (SI, NED, q_nb). -->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <messages>
    <message id="54000" name="GF_IMU">
      <description>One sample of the gyro-free IMU: the interval-average output of each accelerometer.</description>
      <field type="double" name="t_s" units="s">Sim time at the end of the sample interval</field>
      <field type="uint32_t" name="seq">Sequence number on the imu stream (= sample index)</field>
      <field type="uint32_t" name="gps_before">GPS fixes published before this sample: the nav applies them first</field>
      <field type="uint8_t" name="count">Number of accelerometers: the first count entries of accel are used</field>
      <field type="double[12]" name="accel" units="m/s/s">Accelerometer outputs along their sensing axes</field>
    </message>
    <message id="54001" name="GF_TRUTH">
      <description>The full truth record at the IMU centre (bench.truth.TRUTH_DTYPE), lossless.</description>
      <field type="double" name="t_s" units="s">Sim time</field>
      <field type="uint32_t" name="seq">Sequence number on the truth stream</field>
      <field type="double" name="lat_rad" units="rad">Geodetic latitude</field>
      <field type="double" name="lon_rad" units="rad">Longitude</field>
      <field type="double" name="h_m" units="m">Height above the WGS-84 ellipsoid</field>
      <field type="double[3]" name="v_n" units="m/s">NED velocity w.r.t. the Earth</field>
      <field type="double[4]" name="q_nb">Attitude quaternion (w, x, y, z) of C_nb</field>
      <field type="double[3]" name="omega_ib_b" units="rad/s">Body rate w.r.t. inertial space, in b</field>
      <field type="double[3]" name="omega_dot_ib_b" units="rad/s/s">Its mean over the sample interval</field>
      <field type="double[3]" name="f_b" units="m/s/s">Specific force, mean over the sample interval</field>
      <field type="uint8_t" name="on_ground">1 when any wheel touches the ground</field>
    </message>
    <message id="54002" name="GF_NAV_STATE">
      <description>The nav solution (nav.states.nav_dtype without its sigmas, which GF_NAV_SIGMA carries).</description>
      <field type="double" name="t_s" units="s">Sim time of the solution</field>
      <field type="uint32_t" name="seq">Sequence number on the nav state stream (= output record index)</field>
      <field type="double" name="lat_rad" units="rad">Geodetic latitude</field>
      <field type="double" name="lon_rad" units="rad">Longitude</field>
      <field type="double" name="h_m" units="m">Height above the WGS-84 ellipsoid</field>
      <field type="double[3]" name="v_n" units="m/s">NED velocity</field>
      <field type="double[4]" name="q_nb">Attitude quaternion (w, x, y, z)</field>
      <field type="double[3]" name="omega_ib_b" units="rad/s">Body rate w.r.t. inertial space</field>
      <field type="uint8_t" name="count">Number of accelerometers: the first count entries of bias are used</field>
      <field type="double[12]" name="bias" units="m/s/s">Estimated accelerometer biases</field>
      <field type="uint8_t" name="aligning">1 during the parked alignment</field>
    </message>
    <message id="54003" name="GF_NAV_SIGMA">
      <description>The 1-sigma of each state of the GF_NAV_STATE with the same seq.</description>
      <field type="double" name="t_s" units="s">Sim time of the solution</field>
      <field type="uint32_t" name="seq">Sequence number: that of the matching GF_NAV_STATE</field>
      <field type="double[3]" name="sigma_r">Position: lat (rad), lon (rad), h (m)</field>
      <field type="double[3]" name="sigma_v" units="m/s">NED velocity</field>
      <field type="double[3]" name="sigma_eps" units="rad">Attitude error in n</field>
      <field type="double[3]" name="sigma_omega" units="rad/s">Body rate</field>
      <field type="uint8_t" name="count">Number of accelerometers</field>
      <field type="double[12]" name="sigma_bias" units="m/s/s">Accelerometer biases</field>
    </message>
    <message id="54004" name="GF_NAV_INNOVATION">
      <description>One GPS update: innovation, its covariance and the gate's verdict.</description>
      <field type="double" name="t_s" units="s">Time of validity of the fix</field>
      <field type="uint32_t" name="seq">Sequence number on the innovation stream</field>
      <field type="double[6]" name="nu">z - H x: lat (rad), lon (rad), h (m), vN, vE, vD (m/s)</field>
      <field type="double[21]" name="s_upper">Innovation covariance S, upper triangle row by row</field>
      <field type="double" name="nis">Normalised innovation squared</field>
      <field type="uint8_t" name="accepted">1 when the fix passed the gate and was applied</field>
    </message>
    <message id="54005" name="GF_NAV_COVARIANCE">
      <description>The covariance blocks of the GF_NAV_STATE with the same seq (nav.states.COVARIANCE_DTYPE): of position, velocity, attitude and rate, each 3x3 block's upper triangle row by row (11 12 13 22 23 33); no cross-covariances between blocks.</description>
      <field type="double" name="t_s" units="s">Sim time of the solution</field>
      <field type="uint32_t" name="seq">Sequence number: that of the matching GF_NAV_STATE</field>
      <field type="double[6]" name="cov_r_ned" units="m^2">Position error in metres north, east, down</field>
      <field type="double[6]" name="cov_v">NED velocity (m^2/s^2)</field>
      <field type="double[6]" name="cov_eps">Attitude error in n (rad^2)</field>
      <field type="double[6]" name="cov_omega">Body rate (rad^2/s^2)</field>
    </message>
  </messages>
</mavlink>
