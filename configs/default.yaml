# mrairc-rt default configuration: the paper's stage (Eq. 1), its IRC design (Eqs. 3, 6, 17), MRAIRC with
# the MMST adaptive law with configs/schedule.yaml (the MIT-rule law keeps the Eq. 20 gains), the SIL stage
# in lockstep, loopback ZeroMQ endpoints.
# Every key is optional; unknown keys are errors. See mrairc_rt/config.py for the full schema.
loop:
  rate_hz: 10000
  sched_fifo_priority: 80
  spin_us: 50
controller:
  initial: mrairc
  # nominal: the design model; unset = the stage's nominal model (here Eq. 1, the 0 g preset of `stage`)
  kt: 258.0                                        # Eq. 17 (Eq. 7 only bounds it)
  reference_discretisation: loop
  adaptation:
    law: mmst                                      # load bank + oracle gain schedule (docs/method.md);
                                                   # 'normalized' = MIT rule + normalisation + projection,
                                                   # 'paper' = Eqs. 15-16 as printed
    gamma_d: -8.4e9                                # Eq. 20
    gamma_t: -1.2e9
    rho_d: 4.6e-5                                  # normalisation (docs/method.md)
    rho_t: 5.6e-4
  mmst:                                            # chosen by `mrairc-rt tune` (configs/tuned.yaml)
    tau_s: 0.1
    gain_slew_s: 0.01
    hysteresis: 0.05
    schedule_file: schedule.yaml
hal:
  driver: sil
  safe_u_v: 0.0
  sil:
    timing: lockstep
    load_g: 0
zmq:
  command_endpoint: tcp://127.0.0.1:5555
  telemetry_endpoint: tcp://127.0.0.1:5556
