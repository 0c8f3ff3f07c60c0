# Stage file written by `mrairc-rt identify` (4 loads). Validated by mrairc_rt.plant.stagefile.StageFile.
name: example
description: 'Identified by mrairc-rt identify from multisine sweeps on the SIL running configs/stages/example-true.yaml
  (3 nm sensor noise, 16-bit quantisation): the controller''s belief about the example stage.'
nominal_load_g: 0.0
loads:
- load_g: 0.0
  model: {sigma2: 8025526.57, xi: 0.00996704992, wn_rad_s: 3173.03716}
  fit:
    fit_percent: 99.739
    ci95:
      wn_rad_s: [3173.0, 3173.075]
      xi: [0.009955268, 0.009978846]
      sigma2: [8024188.0, 8026866.0]
      residual_um_per_v: [0.04229839, 0.0426352]
    band_hz: [5.0, 810.87]
    n_bins: 806
    residual_um_per_v: 0.042467
    peak_hz: 504.954
    peak_db: 32.039
    source: multisine (open loop)
    stage_time_s: 8.8
  modes:
  - {freq_hz: 1450.002, xi: 0.008006585, dc_gain: 0.02500183}
  - {freq_hz: 3199.99, xi: 0.01499765, dc_gain: 0.01199716}
- load_g: 250.0
  model: {sigma2: 4678489.9, xi: 0.0192533583, wn_rad_s: 2431.42173}
  fit:
    fit_percent: 99.784
    ci95:
      wn_rad_s: [2431.38, 2431.463]
      xi: [0.01923635, 0.01927039]
      sigma2: [4677719.0, 4679261.0]
      residual_um_per_v: [0.04089484, 0.04116514]
    band_hz: [5.0, 684.3]
    n_bins: 680
    residual_um_per_v: 0.04103
    peak_hz: 386.829
    peak_db: 26.259
    source: multisine (open loop)
    stage_time_s: 8.8
  modes:
  - {freq_hz: 1450.007, xi: 0.008000408, dc_gain: 0.02498828}
  - {freq_hz: 3200.001, xi: 0.01498707, dc_gain: 0.01199837}
- load_g: 500.0
  model: {sigma2: 3284914.51, xi: 0.0362836586, wn_rad_s: 2045.60249}
  fit:
    fit_percent: 99.82
    ci95:
      wn_rad_s: [2045.553, 2045.652]
      xi: [0.03625929, 0.03630804]
      sigma2: [3284355.0, 3285474.0]
      residual_um_per_v: [0.04001732, 0.04025947]
    band_hz: [5.0, 607.89]
    n_bins: 603
    residual_um_per_v: 0.040138
    peak_hz: 325.139
    peak_db: 20.689
    source: multisine (open loop)
    stage_time_s: 8.8
  modes:
  - {freq_hz: 1450.0, xi: 0.007994422, dc_gain: 0.02500081}
  - {freq_hz: 3199.994, xi: 0.01499361, dc_gain: 0.01199738}
- load_g: 1000.0
  model: {sigma2: 2044323.67, xi: 0.0866120415, wn_rad_s: 1625.12979}
  fit:
    fit_percent: 99.846
    ci95:
      wn_rad_s: [1625.066, 1625.193]
      xi: [0.0865716, 0.0866525]
      sigma2: [2043955.0, 2044692.0]
      residual_um_per_v: [0.03886523, 0.03909919]
    band_hz: [5.0, 491.51]
    n_bins: 487
    residual_um_per_v: 0.038982
    peak_hz: 256.7
    peak_db: 13.036
    source: multisine (open loop)
    stage_time_s: 8.8
  modes:
  - {freq_hz: 1449.997, xi: 0.00800114, dc_gain: 0.02500266}
  - {freq_hz: 3199.981, xi: 0.01500076, dc_gain: 0.01198953}
family: {frequency: mass, frequency_of: natural, damping: loglinear}
extra_modes:
- {freq_hz: 1450.002, xi: 0.008006585, dc_gain: 0.02500183}
- {freq_hz: 3199.99, xi: 0.01499765, dc_gain: 0.01199716}
provenance:
  identify:
    method: sweep
    driver: sil
    excitation: multisine
    band_hz: [5.0, 4000.0]
    amplitude_v: 1.0
    duration_s: 8.0
    closed_loop: false
    loads_g: [0.0, 250.0, 500.0, 1000.0]
    sil: {noise_nm_rms: 3.0, quantize: true, seed: 0, stage_file: /work/wt-b/configs/stages/example-true.yaml, resonance_pct: 0.0,
      damping_pct: 0.0, gain_pct: 0.0, extra_modes: 0, hysteresis: false}
  command: 'mrairc-rt identify --set hal.sil.stage_file=stages/example-true.yaml --set hal.sil.noise_nm_rms=3 --set
    hal.sil.quantize=true --loads-g 0,250,500,1000 --name example --description Identified by mrairc-rt identify
    from multisine sweeps on the SIL running configs/stages/example-true.yaml (3 nm sensor noise, 16-bit quantisation):
    the controller''s belief about the example stage. --out configs/stages/example.yaml --bode docs/figures/example_bode.png
    --quiet'
  created: '2026-12-15T00:45:25+00:00'
