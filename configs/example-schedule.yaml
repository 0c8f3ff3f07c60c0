# Gain schedule of the MMST law (controller.adaptation.law: mmst), written by
# `mrairc-rt tune --schedule compute --schedule-out`: per load row and scan frequency, the fixed gains
# inside the gain set stable for every load 0-1500 g with the smallest worst RMS ratio to the oracle
# over the row's cell (its load and the loads half-way to its neighbours). A valid config on its own.
controller:
  mmst:
    schedule:
      loads_g: [0.0, 125.0, 250.0, 375.0, 500.0, 750.0, 1000.0, 1250.0, 1500.0]
      freqs_hz: [5.0, 10.0, 20.0]
      kd:
      - [1432.346949, 1434.353828, 1427.261534]
      - [1424.242344, 1421.45446, 1396.178889]
      - [1301.957424, 1295.326364, 1420.890452]
      - [1594.337471, 1392.793491, 1376.351157]
      - [1560.203056, 1360.859126, 1339.44863]
      - [1351.168495, 1393.542939, 1360.682492]
      - [1339.887056, 1338.696432, 1179.432871]
      - [1084.497552, 1168.281794, 1172.384246]
      - [1055.170317, 1044.673878, 1128.388498]
      kt:
      - [558.965596, 558.340739, 560.0218]
      - [530.506787, 531.004193, 535.164408]
      - [484.092354, 485.454245, 512.753501]
      - [511.244127, 487.88295, 490.669996]
      - [481.740668, 462.491537, 466.042862]
      - [426.804379, 431.723052, 436.274025]
      - [399.957366, 400.047595, 389.051844]
      - [342.888976, 361.77616, 361.968826]
      - [332.350238, 333.78926, 346.470362]
      worst_ratio:
      - [1.010437, 1.001653, 0.999802]
      - [1.089816, 1.083503, 1.079954]
      - [1.439801, 1.443804, 1.192762]
      - [1.101681, 1.186367, 1.181346]
      - [1.539287, 1.309539, 1.214571]
      - [1.483879, 1.289313, 1.238383]
      - [1.285339, 1.21082, 1.155887]
      - [1.296073, 1.168414, 1.163064]
      - [1.027593, 1.099475, 1.080119]
      note: 'COARSE schedule (9 rows x 3 frequencies) by scripts/coarse_schedule.py (the present tuner, 1864 s on 2 processes); replace by `mrairc-rt tune --schedule compute`. mrairc-rt tune: per row, the
        gains inside the all-load stable set with the smallest worst RMS ratio to the oracle over the row''s cell (its load and the loads half-way to its neighbours), 2 um raster, 10 um offset'
