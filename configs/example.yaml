# The example stage (README "Your own stage"): the controller's BELIEF is the stage identified from sweeps on the
# SIL (stages/example.yaml, written by `mrairc-rt identify`). Design, safe set, MMST load bank and schedule use it;
# the SIL runs that same identified family here (use example-sil.yaml for the SIL running the true multi-mode
# stage). `mrairc-rt tune --config configs/example.yaml --schedule compute` computes the schedule on this belief.
stage:
  file: stages/example.yaml
controller:
  kt_safe_fraction: 0.79          # the paper's kt = 258 is 0.79 of its all-load stable set's bound (328) at kd 1074
  mmst:
    schedule_file: example-schedule.yaml
    # the load bank compares the models where this stage's loads move its resonance (221-505 Hz), above the
    # raster's low harmonics, where the higher modes' static gain (0.037 um/V, unmodelled) would decide: with the
    # paper's 10-300 Hz the bank could not tell the loads apart on the true stage (docs/method.md section 6)
    prefilter_hz: [200.0, 1000.0]
