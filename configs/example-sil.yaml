# The example stage with the SIL running the TRUE multi-mode stage (stages/example-true.yaml: its own load family
# and two higher modes) while the controller keeps its belief (stages/example.yaml): `mrairc-rt daemon --config
# configs/example-sil.yaml`, `mrairc-rt simulate --config configs/example-sil.yaml ...`. Identical to example.yaml
# but for hal.sil.stage_file. Compute schedules with example.yaml (the belief), never with this one.
stage:
  file: stages/example.yaml
controller:
  kt_safe_fraction: 0.79
  mmst:
    schedule_file: example-schedule.yaml
    # the load bank compares the models where this stage's loads move its resonance (221-505 Hz), above the
    # raster's low harmonics, where the higher modes' static gain (0.037 um/V, unmodelled) would decide: with the
    # paper's 10-300 Hz the bank could not tell the loads apart on the true stage (docs/method.md section 6)
    prefilter_hz: [200.0, 1000.0]
hal:
  sil:
    stage_file: stages/example-true.yaml
