# Issue 23: which of the demo's departures from Appendix B matter, at the paper's budget.
#   python experiments/repro23/prepare.py --out out/repro23            # a year, as --full (GBT on every row)
#   nice -n 10 wetwell sweep --config experiments/repro23/ablation.yaml --out out/repro23-sweep --num-cpus 2
#   python experiments/repro23/evaluate_runs.py --sweep out/repro23-sweep   # emulator + physics, table, curves
# 15,000 iterations per job (Appendix B), evaluated every 2,500 (a deterministic pass over the
# 13 test episodes costs ~25 s; each job's wall time is in the sweep's status).
# The must-show first: seeds 0-2 of the five settings and seed 0 of the other two agents (17 jobs,
# ~2 h on two idle cores), then the rest. A re-run finds finished jobs by identity and resumes an
# unfinished one from its checkpoint. 26 jobs.
name: repro23
retries: 1
base:
  source: emulator
  data: ../../out/repro23/data
  emulator: ../../out/repro23/emulator
  iterations: 15000
  eval_every: 2500
  checkpoint_every: 500
jobs:
  # seed 0: the probabilistic agent under Appendix B, each departure alone, all three (= DEMO_TRAINING),
  # and the other two agents under Appendix B (the paper's ordering; curves of all three side by side)
  - {seed: 0, forecasts: probabilistic}
  - {seed: 0, forecasts: probabilistic, learning_rate: 5.0e-4, lr_final_frac: 0.02}
  - {seed: 0, forecasts: probabilistic, reward.c2: 4.0}
  - {seed: 0, forecasts: probabilistic, reward.start_cost: 0.5}
  - {seed: 0, forecasts: probabilistic, learning_rate: 5.0e-4, lr_final_frac: 0.02, reward.c2: 4.0, reward.start_cost: 0.5}
  - {seed: 0, forecasts: none}
  - {seed: 0, forecasts: perfect}
  # seed 1 of the five settings
  - {seed: 1, forecasts: probabilistic}
  - {seed: 1, forecasts: probabilistic, learning_rate: 5.0e-4, lr_final_frac: 0.02}
  - {seed: 1, forecasts: probabilistic, reward.c2: 4.0}
  - {seed: 1, forecasts: probabilistic, reward.start_cost: 0.5}
  - {seed: 1, forecasts: probabilistic, learning_rate: 5.0e-4, lr_final_frac: 0.02, reward.c2: 4.0, reward.start_cost: 0.5}
  # seed 2 of the five settings
  - {seed: 2, forecasts: probabilistic}
  - {seed: 2, forecasts: probabilistic, learning_rate: 5.0e-4, lr_final_frac: 0.02}
  - {seed: 2, forecasts: probabilistic, reward.c2: 4.0}
  - {seed: 2, forecasts: probabilistic, reward.start_cost: 0.5}
  - {seed: 2, forecasts: probabilistic, learning_rate: 5.0e-4, lr_final_frac: 0.02, reward.c2: 4.0, reward.start_cost: 0.5}
  # seeds 1 and 2 of the other two agents
  - {seed: 1, forecasts: none}
  - {seed: 1, forecasts: perfect}
  - {seed: 2, forecasts: none}
  - {seed: 2, forecasts: perfect}
  # Appendix B trained without ending an episode at its first alarm (the evaluation runs every
  # episode to its end; training that stops at the first alarm never sees what follows one)
  - {seed: 0, forecasts: probabilistic, env_options: {terminate_on_alarm: false}}
  - {seed: 1, forecasts: probabilistic, env_options: {terminate_on_alarm: false}}
  - {seed: 2, forecasts: probabilistic, env_options: {terminate_on_alarm: false}}
  # the forecast inputs in another form, under Appendix B (wetwell.sweep.inputs)
  - {seed: 0, forecasts: probabilistic, env_options: {forecast_inputs: q50}}
  - {seed: 0, forecasts: probabilistic, env_options: {forecast_inputs: delta}}
