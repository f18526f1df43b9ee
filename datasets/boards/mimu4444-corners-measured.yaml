# Built-in board mimu4444-corners-measured: the 8 corner IMUs of the MIMU4444 unit of the shared
# recordings (InvenSense MPU-9150), the nominal layout of mimu4444-corners, and each accelerometer
# axis's sensing point measured over the five recordings exp_1..exp_5 by
# benchmarks/bench_axis_offsets_real.py (two rounds; sigma: the std of the mean over the runs);
# relative to imu0's. See benchmarks/RESULTS_axis_offsets.md.
# imuarray board description: one block per IMU, T_b_i maps IMU axes to the board frame (positions in m)
board_format: 2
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
  accelerometer_axis_offsets:  # m, board frame; rows: board axes x, y, z
    - [0.0, 0.0, 0.0]
    - [0.0, 0.0, 0.0]
    - [0.0, 0.0, 0.0]
  accelerometer_axis_offsets_std:  # m, board frame; rows: board axes x, y, z
    - [0.0, 0.0, 0.0]
    - [0.0, 0.0, 0.0]
    - [0.0, 0.0, 0.0]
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
  accelerometer_axis_offsets:  # m, board frame; rows: board axes x, y, z
    - [0.00065550128109712, 5.171304440184937e-05, 2.8663889090440664e-05]
    - [0.00010590095212963564, 0.0006571376796563127, 5.678363614314678e-05]
    - [-0.000759215139494567, -0.0007996350379368555, -7.70654468693007e-06]
  accelerometer_axis_offsets_std:  # m, board frame; rows: board axes x, y, z
    - [1.6417891471537363e-05, 1.5718269246108276e-05, 8.469824801302167e-06]
    - [3.0980097263530215e-06, 8.89202454788655e-06, 6.3292111427139085e-06]
    - [9.653973711951198e-06, 1.3307708654137495e-05, 6.892077448378736e-06]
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
  accelerometer_axis_offsets:  # m, board frame; rows: board axes x, y, z
    - [-1.157625244166305e-05, 4.167326200436156e-05, -3.668452432745192e-05]
    - [2.6972411630208765e-05, 8.06946910213104e-05, -3.814628370441926e-05]
    - [-0.00023731894892381638, 0.00015287970932746243, -9.40814800213901e-06]
  accelerometer_axis_offsets_std:  # m, board frame; rows: board axes x, y, z
    - [1.0300723297710244e-05, 4.127203523183207e-06, 6.212665165931515e-06]
    - [3.5313118940640375e-06, 5.766820188545566e-06, 8.995598870928933e-06]
    - [6.553938971282458e-05, 4.6184268799076635e-05, 7.64868464205702e-05]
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
  accelerometer_axis_offsets:  # m, board frame; rows: board axes x, y, z
    - [0.0006285707317763955, 0.00010197236750629358, 1.9058118393400436e-05]
    - [0.00010981017443959949, 0.0006218525909021048, -1.5044135442241045e-05]
    - [-0.0009222161288973066, -0.000512353010242691, -2.4960235182010326e-05]
  accelerometer_axis_offsets_std:  # m, board frame; rows: board axes x, y, z
    - [1.0692200743647788e-05, 7.345701554668795e-06, 9.457125427329667e-06]
    - [7.503540284965508e-06, 1.0425042534925817e-05, 8.903158609307042e-06]
    - [4.528265513809393e-05, 4.561952634517413e-05, 8.38767964885566e-05]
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
  accelerometer_axis_offsets:  # m, board frame; rows: board axes x, y, z
    - [-9.620950818107511e-05, -8.163160610111274e-05, 4.186910308778264e-05]
    - [-0.00010443849809453509, -6.932254583492156e-05, 5.6554594254289136e-05]
    - [-0.00028751518906711647, -6.840881500642942e-06, 0.0001155581855232472]
  accelerometer_axis_offsets_std:  # m, board frame; rows: board axes x, y, z
    - [1.0385309998164523e-05, 7.344520393347381e-06, 5.588768008801481e-06]
    - [9.459538762060778e-06, 8.764662649816088e-06, 5.453888446353457e-06]
    - [5.934061950950789e-05, 4.428503164971277e-05, 2.472987073140605e-05]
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
  accelerometer_axis_offsets:  # m, board frame; rows: board axes x, y, z
    - [0.0005950832837706634, 1.692448061065816e-05, 6.902552049069226e-05]
    - [9.152747218721427e-06, 0.0005972498892692106, 6.691707047103482e-05]
    - [-0.0010523044153202302, -0.0008528373971573062, 0.00016103979340665694]
  accelerometer_axis_offsets_std:  # m, board frame; rows: board axes x, y, z
    - [6.513125696876727e-06, 9.41270724969581e-06, 6.859637377218409e-06]
    - [1.2507693772641159e-05, 8.02618536557079e-06, 8.052113137021636e-06]
    - [5.31147322755476e-05, 3.8810704064749884e-05, 1.9397018310143634e-05]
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
  accelerometer_axis_offsets:  # m, board frame; rows: board axes x, y, z
    - [-8.154325814866025e-05, 1.9871719115007555e-05, -8.254411532119942e-06]
    - [-7.53668290904971e-05, 2.643371553829944e-05, 1.400869538464471e-05]
    - [-0.0005126953785170201, 7.169398721261827e-05, 0.00010373699851626327]
  accelerometer_axis_offsets_std:  # m, board frame; rows: board axes x, y, z
    - [1.3965805184886733e-05, 5.4895988185302025e-06, 6.8906927896362555e-06]
    - [1.7290527037261125e-05, 7.033722826601708e-06, 1.2016607001575488e-05]
    - [9.751624519740656e-05, 3.657862324044363e-05, 5.314779468812166e-05]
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
  accelerometer_axis_offsets:  # m, board frame; rows: board axes x, y, z
    - [0.0005869347305593811, 0.0001234030554528086, 4.24230687566132e-05]
    - [5.8982198027597574e-05, 0.000607820486344557, 2.1094450983107295e-05]
    - [-0.0012971423650127612, -0.0006675406659075984, 0.00011559544606245026]
  accelerometer_axis_offsets_std:  # m, board frame; rows: board axes x, y, z
    - [1.700443488067077e-05, 6.268611937081065e-06, 3.538112473658252e-06]
    - [1.0171948164633784e-05, 1.0616400599347114e-05, 6.657679766264826e-06]
    - [0.00011268742754292119, 3.850667804451123e-05, 7.379396396768966e-05]
