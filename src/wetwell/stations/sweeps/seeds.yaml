# The evaluation's quartiles across seeds (DIGEST §7 table): the three state variants x 5 seeds
# at the paper's reward (c1 = 1, c2 = 0.4), on a simulated 365-day history.
#   wetwell sweep --config stations/sweeps/seeds.yaml --out out/seeds
name: seeds
retries: 2
base:
  source: pipeline
  station: default.yaml
  pipeline: {days: 365}
  iterations: 15000
  eval_every: 50
grid:
  forecasts: [none, probabilistic, perfect]
  seed: [0, 1, 2, 3, 4]
