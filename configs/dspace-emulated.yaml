# The dSPACE MicroLabBox-style driver stub on its emulated board (wired to the SIL stage), 1000 g.
hal:
  driver: dspace
  dspace: {board: emulated, dac_channel: 1, adc_channel: 1}
  sil: {load_g: 1000, quantize: true}
