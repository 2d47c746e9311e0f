# Four seeds of the toy tank: the quickest real sweep (the benchmark's jobs).
#   wetwell sweep --config stations/sweeps/toy_seeds.yaml --out out/toy_seeds
name: toy-seeds
retries: 2
base:
  source: toy
  iterations: 200
  eval_every: 20
grid:
  seed: [0, 1, 2, 3]
