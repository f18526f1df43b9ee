# Built-in board mimu4444: InvenSense MPU-9150 IMUs, all 32 of the 4 x 4 grid at 6.3 mm pitch, top (z = +1 mm) and bottom (z = -1 mm);
# ranges as the recordings configure them: +-16 g and +-2000 deg/s.
# imuarray board description: one block per IMU, T_b_i maps IMU axes to the board frame (positions in m)
board_format: 1
name: MIMU4444
imu0:
  name: imu00
  T_b_i:
    - [1.0, 0.0, 0.0, -0.00945]
    - [0.0, 1.0, 0.0, 0.00315]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 0
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu1:
  name: imu01
  T_b_i:
    - [0.0, -1.0, 0.0, -0.00945]
    - [-1.0, 0.0, 0.0, 0.00315]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 1
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu2:
  name: imu02
  T_b_i:
    - [1.0, 0.0, 0.0, -0.00945]
    - [0.0, 1.0, 0.0, 0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 2
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu3:
  name: imu03
  T_b_i:
    - [0.0, -1.0, 0.0, -0.00945]
    - [-1.0, 0.0, 0.0, 0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 3
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu4:
  name: imu04
  T_b_i:
    - [1.0, 0.0, 0.0, -0.00945]
    - [0.0, 1.0, 0.0, -0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 4
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu5:
  name: imu05
  T_b_i:
    - [0.0, -1.0, 0.0, -0.00945]
    - [-1.0, 0.0, 0.0, -0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 5
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu6:
  name: imu06
  T_b_i:
    - [1.0, 0.0, 0.0, -0.00945]
    - [0.0, 1.0, 0.0, -0.00315]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 6
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu7:
  name: imu07
  T_b_i:
    - [0.0, -1.0, 0.0, -0.00945]
    - [-1.0, 0.0, 0.0, -0.00315]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 7
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu8:
  name: imu08
  T_b_i:
    - [1.0, 0.0, 0.0, -0.00315]
    - [0.0, 1.0, 0.0, 0.00315]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 8
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu9:
  name: imu09
  T_b_i:
    - [0.0, -1.0, 0.0, -0.00315]
    - [-1.0, 0.0, 0.0, 0.00315]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 9
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu10:
  name: imu10
  T_b_i:
    - [1.0, 0.0, 0.0, -0.00315]
    - [0.0, 1.0, 0.0, 0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 10
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu11:
  name: imu11
  T_b_i:
    - [0.0, -1.0, 0.0, -0.00315]
    - [-1.0, 0.0, 0.0, 0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 11
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu12:
  name: imu12
  T_b_i:
    - [1.0, 0.0, 0.0, -0.00315]
    - [0.0, 1.0, 0.0, -0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 12
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu13:
  name: imu13
  T_b_i:
    - [0.0, -1.0, 0.0, -0.00315]
    - [-1.0, 0.0, 0.0, -0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 13
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu14:
  name: imu14
  T_b_i:
    - [1.0, 0.0, 0.0, -0.00315]
    - [0.0, 1.0, 0.0, -0.00315]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 14
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu15:
  name: imu15
  T_b_i:
    - [0.0, -1.0, 0.0, -0.00315]
    - [-1.0, 0.0, 0.0, -0.00315]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 15
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu16:
  name: imu16
  T_b_i:
    - [1.0, 0.0, 0.0, 0.00315]
    - [0.0, 1.0, 0.0, 0.00315]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 16
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu17:
  name: imu17
  T_b_i:
    - [0.0, -1.0, 0.0, 0.00315]
    - [-1.0, 0.0, 0.0, 0.00315]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 17
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu18:
  name: imu18
  T_b_i:
    - [1.0, 0.0, 0.0, 0.00315]
    - [0.0, 1.0, 0.0, 0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 18
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu19:
  name: imu19
  T_b_i:
    - [0.0, -1.0, 0.0, 0.00315]
    - [-1.0, 0.0, 0.0, 0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 19
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu20:
  name: imu20
  T_b_i:
    - [1.0, 0.0, 0.0, 0.00315]
    - [0.0, 1.0, 0.0, -0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 20
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu21:
  name: imu21
  T_b_i:
    - [0.0, -1.0, 0.0, 0.00315]
    - [-1.0, 0.0, 0.0, -0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 21
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu22:
  name: imu22
  T_b_i:
    - [1.0, 0.0, 0.0, 0.00315]
    - [0.0, 1.0, 0.0, -0.00315]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 22
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu23:
  name: imu23
  T_b_i:
    - [0.0, -1.0, 0.0, 0.00315]
    - [-1.0, 0.0, 0.0, -0.00315]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 23
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu24:
  name: imu24
  T_b_i:
    - [1.0, 0.0, 0.0, 0.00945]
    - [0.0, 1.0, 0.0, 0.00315]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 24
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu25:
  name: imu25
  T_b_i:
    - [0.0, -1.0, 0.0, 0.00945]
    - [-1.0, 0.0, 0.0, 0.00315]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 25
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu26:
  name: imu26
  T_b_i:
    - [1.0, 0.0, 0.0, 0.00945]
    - [0.0, 1.0, 0.0, 0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 26
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu27:
  name: imu27
  T_b_i:
    - [0.0, -1.0, 0.0, 0.00945]
    - [-1.0, 0.0, 0.0, 0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 27
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu28:
  name: imu28
  T_b_i:
    - [1.0, 0.0, 0.0, 0.00945]
    - [0.0, 1.0, 0.0, -0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 28
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu29:
  name: imu29
  T_b_i:
    - [0.0, -1.0, 0.0, 0.00945]
    - [-1.0, 0.0, 0.0, -0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 29
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu30:
  name: imu30
  T_b_i:
    - [1.0, 0.0, 0.0, 0.00945]
    - [0.0, 1.0, 0.0, -0.00315]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 30
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu31:
  name: imu31
  T_b_i:
    - [0.0, -1.0, 0.0, 0.00945]
    - [-1.0, 0.0, 0.0, -0.00315]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 31
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
