# The default station (default.yaml) as a utility pays for it and its motors allow: a two-rate
# tariff (day ≈ 2 × night), motor limits of 6 starts per hour, 10 min minimum run and rest,
# alternation by run hours, and a daily clean-out that pumps the well down to 3.5 m in the
# night window (docs/tariffs.md). Everything else is default.yaml's.
extends: default.yaml
name: default_motors

_limits: &limits {max_starts_per_hour: 6, max_starts_per_day: 100, min_run_s: 600, min_rest_s: 600}

_vfd_pump: &vfd_pump
  rated_power_kw: 110
  drive: {kind: vfd, rated_freq_hz: 50, min_freq_hz: 35, max_freq_hz: 50}
  curve: {shutoff_head_m: 12.0, k_s2_m5: 5.0}
  efficiency: {bep_flow_m3s: 0.85, bep_efficiency: 0.72}
  motor_drive_efficiency: 0.93
  limits: *limits

pumps:
  - {<<: *vfd_pump, name: P1}
  - {<<: *vfd_pump, name: P2}
  - {<<: *vfd_pump, name: P3}
  - {<<: *vfd_pump, name: P4}
  - <<: *vfd_pump
    name: P5
    drive: {kind: fixed, rated_freq_hz: 50}

tariff:
  currency: EUR
  timezone: Europe/Lisbon
  time_of_use:
    default_per_kwh: 0.08              # night, weekends and holidays
    periods:
      - {days: [mon, tue, wed, thu, fri], from_h: 7, to_h: 23, price_per_kwh: 0.16}

cleanout:
  level_m: 3.5
  every_h: 24
  window_h: [2, 6]                      # start in the night, when the intake is lowest

alternation: {by: run_hours}
