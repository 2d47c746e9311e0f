# The paper's station (Filipe, Bessa et al., Applied Energy 2019, §2 of docs/DIGEST):
# five 110 kW submersible pumps, four on variable-frequency drives and the fifth on a
# soft starter, 1,800-14,400 m3/h. The paper gives no pump curves; these are calibrated so
# the rule control reproduces its energy intensity and level statistics (docs/station.md).
name: default

_vfd_pump: &vfd_pump
  rated_power_kw: 110
  drive: {kind: vfd, rated_freq_hz: 50, min_freq_hz: 35, max_freq_hz: 50}
  curve: {shutoff_head_m: 12.0, k_s2_m5: 5.0}
  efficiency: {bep_flow_m3s: 0.85, bep_efficiency: 0.72}
  motor_drive_efficiency: 0.93

pumps:
  - {<<: *vfd_pump, name: P1}
  - {<<: *vfd_pump, name: P2}
  - {<<: *vfd_pump, name: P3}
  - {<<: *vfd_pump, name: P4}
  - <<: *vfd_pump
    name: P5
    drive: {kind: fixed, rated_freq_hz: 50}

tank:
  plan_area_m2: 600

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
  share: 0.5

control:
  step_s: 120
  physics_substeps: 2

rules:
  kp_hz_per_m: 12.0
  ki_hz_per_m_s: 0.02
  start_delay_s: 120
  stop_delay_s: 240

scada:
  timestamp: {column: timestamp, timezone: UTC}
  gap_tolerance_s: 600
  columns: {}   # the virtual station writes canonical names and units

virtual:
  initial_level_m: 6.0
