# A test station of our own (issue 15): four pumps of two sizes on one rising main, a 15-min
# control step. Two large 110 kW VFD pumps as at the default station, one small 75 kW VFD pump
# and one small fixed-speed pump (the same 75 kW curve). Used to check that identification,
# the emulator and the controllers assume neither equal pumps nor a 2-min step.
name: two_sizes

_big: &big
  rated_power_kw: 110
  drive: {kind: vfd, rated_freq_hz: 50, min_freq_hz: 35, max_freq_hz: 50}
  curve: {shutoff_head_m: 12.0, k_s2_m5: 5.0}
  efficiency: {bep_flow_m3s: 0.85, bep_efficiency: 0.72}
  motor_drive_efficiency: 0.93

_small: &small
  rated_power_kw: 75
  drive: {kind: vfd, rated_freq_hz: 50, min_freq_hz: 30, max_freq_hz: 50}
  curve: {shutoff_head_m: 13.0, k_s2_m5: 30.0}
  efficiency: {bep_flow_m3s: 0.32, bep_efficiency: 0.68}
  motor_drive_efficiency: 0.92

pumps:
  - {<<: *big, name: B1}
  - {<<: *big, name: B2}
  - {<<: *small, name: S1}
  - <<: *small
    name: S2
    drive: {kind: fixed, rated_freq_hz: 50}

tank:
  plan_area_m2: 3000

rising_main:
  discharge_elevation_m: 10.0
  friction_s2_m5: 0.15

levels:
  bottom_m: 2.5
  band_low_m: 3.0
  band_high_m: 7.2
  setpoint_m: 6.0
  setpoint_tolerance_frac: 0.10
  alarm_m: 7.2
  overflow_m: 8.0

bypass:
  share: 0.3

control:
  step_s: 900
  physics_substeps: 4

rules:
  kp_hz_per_m: 1.5
  ki_hz_per_m_s: 0.0015
  start_delay_s: 360
  stop_delay_s: 600
  high_level_all_on_m: 7.5     # float switch: every pump at full speed (keeps the rules off 8.0 m) ...
  high_level_off_m: 7.2        # ... until the level is back below the alarm level

scada:
  timestamp: {column: timestamp, timezone: UTC}
  gap_tolerance_s: 1800         # the historian writes up to 20-min intervals in normal operation
  columns: {}   # the virtual station writes canonical names and units

virtual:
  initial_level_m: 6.0
  intake:                      # calibrated: winter months near 10,000 m3/h (DIGEST §1)
    dry_weather_mean_m3h: 4000
    daily_amplitude_frac: 0.30
    weekend_factor: 0.93
    winter_factor: 1.45
    storms_per_day_winter: 0.65
    storms_per_day_summer: 0.08
    storm_peak_mean_m3h: 4000
    storm_duration_h_mean: 4.0
    fast_response_h: 1.0
    slow_response_h: 24.0
    slow_share: 0.45
    wet_spell_boost: 2.5
    wet_spell_days_mean: 10
    wet_spells_per_year: 5
    noise_frac: 0.03
    max_m3h: 10000
  recorder:                    # the paper's historian: 68.9 % at 2 min, 16.1 % at 3 min, 8.5 % > 5 min
    interval_min: [2, 3, 4, 5]
    interval_share: [0.689, 0.161, 0.040, 0.025]
    long_interval_min: [6, 20]
    level_noise_m: 0.01
    flow_noise_frac: 0.015
    power_noise_kw: 0.5
    outages_per_year: 80       # ~330 episodes in 3.75 years, like the paper's history (65 test episodes)
    outage_hours_mean: 3
  maintenance:
    outages_per_pump_per_year: 3
    duration_days_mean: 2
