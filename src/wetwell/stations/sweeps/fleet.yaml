# A fleet: three stations, each from its own history (simulated here; give
# `pipeline.history: FILE` per station for a utility's exports), ingested, forecast, emulated,
# trained with 3 seeds at the paper's two reward settings. One table per station and a fleet
# summary (energy saved, alarms avoided) in results.md.
# The three stations are variants of the default one (station_overrides); a real fleet lists
# its station files instead:  jobs: [{station: st01.yaml, pipeline.history: st01.csv}, ...]
#   wetwell sweep --config stations/sweeps/fleet.yaml --out out/fleet --address auto
name: fleet
retries: 2
base:
  source: pipeline
  station: default.yaml
  forecasts: probabilistic
  pipeline: {days: 365}
  iterations: 15000
  eval_every: 50
grid:
  reward:
    - {c1: 1.0, c2: 0.5}
    - {c1: 0.5, c2: 1.0}
  seed: [0, 1, 2]
jobs:
  - {station_overrides: {name: north}, pipeline.sim_seed: 1}
  - {station_overrides: {name: east, tank.plan_area_m2: 450}, pipeline.sim_seed: 2}
  - {station_overrides: {name: south, tank.plan_area_m2: 800, virtual.intake.dry_weather_mean_m3h: 5000}, pipeline.sim_seed: 3}
