# The reward trade-off (DIGEST §7) as a curve: 8 settings (c1, c2), the paper's two included,
# x 3 seeds, probabilistic forecasts, on a simulated 365-day history of the default station.
#   wetwell sweep --config stations/sweeps/tradeoff.yaml --out out/tradeoff \
#       --reference REPORT_DIR/evaluation.json
name: tradeoff
retries: 2
base:
  source: pipeline
  station: default.yaml
  forecasts: probabilistic
  pipeline:
    days: 365
    sim_seed: 0
  iterations: 15000            # Appendix B
  eval_every: 50
grid:
  reward:                      # energy weight c2/(c1+c2) from 0.17 to 0.83
    - {c1: 1.0, c2: 0.2}
    - {c1: 1.0, c2: 0.4}
    - {c1: 1.0, c2: 0.5}       # the paper's "alarms" setting
    - {c1: 1.0, c2: 0.75}
    - {c1: 1.0, c2: 1.0}
    - {c1: 0.75, c2: 1.0}
    - {c1: 0.5, c2: 1.0}       # the paper's "energy" setting
    - {c1: 0.2, c2: 1.0}
  seed: [0, 1, 2]
