# The dSPACE MicroLabBox-style driver on a board emulated in a process of its own, with its registers in shared
# memory (/dev/shm/mrairc-board) and an output watchdog that outlives the daemon (docs/faults.md):
#   mrairc-rt emulator --config dspace-shm.yaml     # first: the board (the stage of hal.sil, 1000 g)
#   mrairc-rt daemon --config dspace-shm.yaml       # then the loop; it arms the board's watchdog at activation
hal:
  driver: dspace
  watchdog_ms: 50                                  # no DAC write for 50 ms -> the output goes to safe_u_v
  dspace: {board: shm, shm_name: mrairc-board, dac_channel: 1, adc_channel: 1}
  sil: {load_g: 1000}
