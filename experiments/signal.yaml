# The benchmark's adaptation signal: does one push show the hidden properties that the look-alike twins differ in?
name: signal
question: Does a single 5 cm push make the two twins of a shape (same footprint and colour, other weights and friction) look different at the model's 32 px?
budget: >
  No training: 35 look-alike pairs x 8 seeded push sequences of 5 pushes each through PushingEnv, rendered at
  64 px and measured at 32 px (about 2 min on one core).
protocol: >
  Target set when the benchmark was designed: twin PSNR at 32 px <= 30 dB and >= 70 % of single pushes moving a
  footprint vertex of one twin at least 1 px (3.1 mm) away from the other's.
evaluations:
  twins:
    command: script
    script: experiments/adaptation_signal.py
    options: --pushes 8 --chained 5 --seed 0
claims:
  twin_psnr32:
    what: PSNR between the twins' 32 px frames after one push (MSE pooled over 35 pairs x 8 pushes)
    value: {evaluation: twins, key: figures.twin_psnr32, unit: dB}
  twin_frac_ge1px:
    what: share of single pushes after which the twins' footprints differ by >= 1 px at 32 px
    value: {evaluation: twins, key: figures.frac_ge1px}
