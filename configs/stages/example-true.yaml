# The example's true multi-mode stage (the SIL's plant, not the controller's belief).
# See README 'Your own stage' and docs/method.md section 6.
name: example-true
description: 'The example''s TRUE stage, for the SIL (hal.sil.stage_file): a stage that is not the paper''s. First
  mode 505 Hz at 0 g (xi 0.010: 34 dB above its DC gain, 32 dB absolute), an effective moving mass of 320 g to which
  a load adds 0.9 x its mass (its natural frequency falls to 221 Hz at 1500 g), damping rising with load, the DC gain falling 4 % to
  1500 g; two higher modes (1.45 and 3.2 kHz). The controller never sees this file: it uses the stage identified
  from it (example.yaml).'
nominal_load_g: 0.0
loads:
- load_g: 0.0
  model: {sigma2: 8054386.8, xi: 0.01, wn_rad_s: 3173.0086}
- load_g: 300.0
  model: {sigma2: 4324796.1, xi: 0.022, wn_rad_s: 2336.7929}
- load_g: 700.0
  model: {sigma2: 2648621.5, xi: 0.06, wn_rad_s: 1841.5539}
- load_g: 1500.0
  model: {sigma2: 1475833.7, xi: 0.16, wn_rad_s: 1388.9544}
family: {frequency: mass, frequency_of: natural, damping: loglinear}
extra_modes:
- {freq_hz: 1450.0, xi: 0.008, dc_gain: 0.025}
- {freq_hz: 3200.0, xi: 0.015, dc_gain: 0.012}
provenance: {made_by: 'hand (docs/method.md section 6): f = 505 Hz sqrt(320 / (320 + 0.9 m)), xi and DC gain at
    the anchors, log-linear xi between them'}
