# Issue 23: which of the demo's departures from Appendix B matter, at a reduced budget.
#   python experiments/repro23/prepare.py --out out/repro23            # a year, as --full (GBT on every row)
#   nice -n 10 wetwell sweep --config experiments/repro23/ablation.yaml --out out/repro23-sweep --num-cpus 2
#   python experiments/repro23/evaluate_runs.py --sweep out/repro23-sweep   # emulator + physics, table, curves
# 2,000 iterations per job (the demo's budget; Appendix B: 15,000), evaluated every 100.
# Seeds are the outer axis: every setting has its seed-0 run before any has its seed-1 run.
name: repro23
retries: 1
base:
  source: emulator
  data: ../../out/repro23/data
  emulator: ../../out/repro23/emulator
  iterations: 2000
  eval_every: 100
  checkpoint_every: 1000
grid:
  seed: [0, 1]
jobs:
  # the probabilistic agent: Appendix B, each departure alone, all three (= DEMO_TRAINING)
  - {forecasts: probabilistic}
  - {forecasts: probabilistic, learning_rate: 5.0e-4, lr_final_frac: 0.02}
  - {forecasts: probabilistic, reward.c2: 4.0}
  - {forecasts: probabilistic, reward.start_cost: 0.5}
  - {forecasts: probabilistic, learning_rate: 5.0e-4, lr_final_frac: 0.02, reward.c2: 4.0, reward.start_cost: 0.5}
  # the other two agents under Appendix B and under all three
  - {forecasts: none}
  - {forecasts: perfect}
  - {forecasts: none, learning_rate: 5.0e-4, lr_final_frac: 0.02, reward.c2: 4.0, reward.start_cost: 0.5}
  - {forecasts: perfect, learning_rate: 5.0e-4, lr_final_frac: 0.02, reward.c2: 4.0, reward.start_cost: 0.5}
  # the forecast inputs in another form, under Appendix B (wetwell.sweep.inputs)
  - {forecasts: probabilistic, env_options: {forecast_inputs: q50}}
  - {forecasts: probabilistic, env_options: {forecast_inputs: delta}}
