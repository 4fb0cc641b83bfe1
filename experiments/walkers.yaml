# walkers (the KTH-shaped benchmark): does the hidden style leave anything for a context to add?
name: walkers
question: Does a walker's hidden style change the frames that a model must predict beyond what its 10 context frames already show?
budget: >
  No training: 9 test persons' videos (6 motions x 4 scenarios, 20 frames each) rendered with shared random
  draws, so that two persons' videos differ only by their style; 864 pairs measured at 32 px (about 1 min on
  one core). The models' side (an oracle given the true style gains -0.00 [-0.17, +0.18] dB over SAVP, 1,200
  steps of the kth-cpu preset) is the record in docs/findings.md; its runs are not shipped.
protocol: >
  Walkers counts as carrying an adaptation signal only if the style separates the twins' future frames
  clearly more than their context frames (future - context PSNR below -1 dB with a CI excluding it) and an
  oracle given the style gains over SAVP with a CI excluding 0; otherwise the docs say it has no signal at 32 px.
evaluations:
  style-twins:
    command: script
    script: experiments/walkers_signal.py
    options: --frames 20 --seed 0
claims:
  walkers_twin_future_psnr32:
    what: PSNR between two persons' frames 11-20 rendered with the same draws (864 pairs, 32 px)
    value: {evaluation: style-twins, key: figures.future_psnr32, unit: dB}
  walkers_twin_future_minus_context:
    what: twin PSNR over frames 11-20 minus over the 10 context frames (negative where the future shows more style)
    value: {evaluation: style-twins, key: figures.future_minus_context, unit: dB}
