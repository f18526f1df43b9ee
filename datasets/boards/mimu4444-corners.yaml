# Built-in board mimu4444-corners: InvenSense MPU-9150 IMUs, the 8 corner IMUs streamed in the real recordings, named by their index among the 32;
# ranges as the recordings configure them: +-16 g and +-2000 deg/s.
# imuarray board description: one block per IMU, T_b_i maps IMU axes to the board frame (positions in m)
board_format: 1
name: MIMU4444-corners
imu0:
  name: imu02
  T_b_i:
    - [1.0, 0.0, 0.0, -0.00945]
    - [0.0, 1.0, 0.0, 0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 0
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu1:
  name: imu03
  T_b_i:
    - [0.0, -1.0, 0.0, -0.00945]
    - [-1.0, 0.0, 0.0, 0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 1
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu2:
  name: imu04
  T_b_i:
    - [1.0, 0.0, 0.0, -0.00945]
    - [0.0, 1.0, 0.0, -0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 2
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu3:
  name: imu05
  T_b_i:
    - [0.0, -1.0, 0.0, -0.00945]
    - [-1.0, 0.0, 0.0, -0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 3
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu4:
  name: imu26
  T_b_i:
    - [1.0, 0.0, 0.0, 0.00945]
    - [0.0, 1.0, 0.0, 0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 4
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu5:
  name: imu27
  T_b_i:
    - [0.0, -1.0, 0.0, 0.00945]
    - [-1.0, 0.0, 0.0, 0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 5
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu6:
  name: imu28
  T_b_i:
    - [1.0, 0.0, 0.0, 0.00945]
    - [0.0, 1.0, 0.0, -0.00945]
    - [0.0, 0.0, 1.0, 0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 6
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
imu7:
  name: imu29
  T_b_i:
    - [0.0, -1.0, 0.0, 0.00945]
    - [-1.0, 0.0, 0.0, -0.00945]
    - [0.0, 0.0, -1.0, -0.001]
    - [0.0, 0.0, 0.0, 1.0]
  gyroscope: 7
  accelerometer_range: 156.9064  # m/s^2
  gyroscope_range: 34.90658503988659  # rad/s
