# A second station, unlike the default: an inlet tunnel pumped by eight VFD pumps of two
# sizes (4 x 185 kW, 4 x 350 kW) on one rising main, a 15-min control step, and pump P8 out
# of service (available: false). The tunnel's level->volume table has a flat sump at the
# bottom (0-0.8 m holds no usable volume). Curves are ours, sized so every pump lifts at the
# alarm level at minimum frequency and the seven available pumps carry the largest intake
# (docs/ingest.md, "The tunnel station"). Its SCADA export is written the way a utility
# sends it: `wetwell simulate --station stations/tunnel.yaml --out tunnel.xlsx`.
name: tunnel

_small: &small
  rated_power_kw: 185
  drive: {kind: vfd, rated_freq_hz: 50, min_freq_hz: 40, max_freq_hz: 50}
  curve: {shutoff_head_m: 28.0, k_s2_m5: 17.2}
  efficiency: {bep_flow_m3s: 0.80, bep_efficiency: 0.80}
  motor_drive_efficiency: 0.95

_large: &large
  rated_power_kw: 350
  drive: {kind: vfd, rated_freq_hz: 50, min_freq_hz: 40, max_freq_hz: 50}
  curve: {shutoff_head_m: 28.0, k_s2_m5: 4.9}
  efficiency: {bep_flow_m3s: 1.50, bep_efficiency: 0.82}
  motor_drive_efficiency: 0.95

pumps:
  - {<<: *small, name: P1}
  - {<<: *small, name: P2}
  - {<<: *small, name: P3}
  - {<<: *small, name: P4}
  - {<<: *large, name: P5}
  - {<<: *large, name: P6}
  - {<<: *large, name: P7}
  - {<<: *large, name: P8, available: false}   # out of service (motor rewinding)

tank:                         # the inlet tunnel: a flat sump, then a widening section
  level_m:   [0.0, 0.8, 1.5,  2.5,  3.5,  4.5,   5.5,   6.5,   7.0]
  volume_m3: [0.0, 0.0, 400, 2000, 5000, 9000, 13500, 18000, 20500]

rising_main:
  discharge_elevation_m: 18.0
  friction_s2_m5: 0.05

levels:
  bottom_m: 1.0
  band_low_m: 1.5
  band_high_m: 5.5
  setpoint_m: 3.5
  setpoint_tolerance_frac: 0.10
  alarm_m: 5.5
  overflow_m: 6.5

bypass:
  share: 0.3

control:
  step_s: 900                 # 15-min control step; physics substeps follow from it

rules:
  kp_hz_per_m: 4.0
  ki_hz_per_m_s: 0.001
  start_delay_s: 900
  stop_delay_s: 1800
  high_level_all_on_m: 5.8
  high_level_off_m: 5.5

scada:                        # the utility's export (written by station/export.py)
  sheet: Historico
  header_rows: 1              # one units row under the header
  timestamp: {column: Data/Hora, timezone: Europe/Lisbon, format: "%d/%m/%Y %H:%M"}
  columns:
    level_m: {column: Nivel Tunel, unit: m}
    inflow_m3h: {column: Volume Afluente, unit: m3/15 min}
    outflow_m3h: {column: Caudal Elevado, unit: m3/h}
    pump1_power_kw: {column: B1 Potencia, unit: kW}
    pump1_freq_hz: {column: B1 Frequencia, unit: Hz}
    pump2_power_kw: {column: B2 Potencia, unit: kW}
    pump2_freq_hz: {column: B2 Frequencia, unit: Hz}
    pump3_power_kw: {column: B3 Potencia, unit: kW}
    pump3_freq_hz: {column: B3 Frequencia, unit: Hz}
    pump4_power_kw: {column: B4 Potencia, unit: kW}
    pump4_freq_hz: {column: B4 Frequencia, unit: Hz}
    pump5_power_kw: {column: B5 Potencia, unit: kW}
    pump5_freq_hz: {column: B5 Frequencia, unit: Hz}
    pump6_power_kw: {column: B6 Potencia, unit: kW}
    pump6_freq_hz: {column: B6 Frequencia, unit: Hz}
    pump7_power_kw: {column: B7 Potencia, unit: kW}
    pump7_freq_hz: {column: B7 Frequencia, unit: Hz}
    pump8_power_kw: {column: B8 Potencia, unit: kW}
    pump8_freq_hz: {column: B8 Frequencia, unit: Hz}

virtual:
  initial_level_m: 3.5
  intake:
    dry_weather_mean_m3h: 9000
    daily_amplitude_frac: 0.30
    weekend_factor: 0.93
    winter_factor: 1.3
    storms_per_day_winter: 0.5
    storms_per_day_summer: 0.08
    storm_peak_mean_m3h: 7000
    storm_duration_h_mean: 4.0
    noise_frac: 0.03
    max_m3h: 24000
  recorder:                   # a regular 15-min export
    interval_min: [15]
    interval_share: [1.0]
    long_interval_min: [15, 15]
    level_noise_m: 0.01
    flow_noise_frac: 0.015
    power_noise_kw: 1.0
    outages_per_year: 40       # the telemetry link drops now and then: episodes end there
    outage_hours_mean: 4
  maintenance:
    outages_per_pump_per_year: 2
    duration_days_mean: 3
