# The load presets of the paper's Fig. 3 / Fig. 9 (0, 200, 400, 800, 1000 g). 0 g is the identified Eq. 1;
# the others follow the reconstruction rule (hal/presets.py): the paper gives only the end points
# (205 Hz / 18.5 dB at 0 g, 98.4 Hz / -1.73 dB at 1000 g). Any preset may carry explicit parameters instead,
# e.g. {load_g: 500, model: {sigma2: 6.0e5, xi: 0.15, wn_rad_s: 840.0}}.
stage:
  rule: {dc_gain: 0.71607890, f0_hz: 205.0, peak0_db: 18.5, f1_hz: 98.4, peak1_db: -1.73, m1_g: 1000.0}
  presets:
    - {load_g: 0, model: {b0: 1.198e6, a1: 110.0, a0: 1.673e6}}
    - {load_g: 200}
    - {load_g: 400}
    - {load_g: 800}
    - {load_g: 1000}
