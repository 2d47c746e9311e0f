# The trade-off sweep measured on the 2-core development machine (benchmarks/results/sweep.md):
# the 8 reward settings of tradeoff.yaml x 2 seeds, 1,000 iterations each (evaluated every
# 100), perfect forecasts (no forecast fit), on a simulated 120-day history. Seeds are the
# outer axis, so every setting has one run before any has two.
#   wetwell sweep --config stations/sweeps/tradeoff_quick.yaml --out out/tradeoff_quick
name: tradeoff-quick
retries: 2
base:
  source: pipeline
  station: default.yaml
  forecasts: perfect
  pipeline:
    days: 120
    sim_seed: 0
  iterations: 1000
  eval_every: 100
grid:
  seed: [0, 1]
  reward:
    - {c1: 1.0, c2: 0.2}
    - {c1: 1.0, c2: 0.4}
    - {c1: 1.0, c2: 0.5}       # the paper's "alarms" setting
    - {c1: 1.0, c2: 0.75}
    - {c1: 1.0, c2: 1.0}
    - {c1: 0.75, c2: 1.0}
    - {c1: 0.5, c2: 1.0}       # the paper's "energy" setting
    - {c1: 0.2, c2: 1.0}
