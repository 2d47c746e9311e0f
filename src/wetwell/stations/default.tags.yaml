# OPC UA tag map of the virtual station served by `wetwell plant serve` (docs/service.md).
# A utility copies this file and changes the node ids, units and limits to its own SCADA;
# the service reads the `reads`, validates them, and writes only the `setpoints`.
station: default
stale_after_s: 360            # a reading older than 3 control steps [station s] is stale

reads:
  level_m:     {node: "ns=2;s=Station.Level",   unit: m,    min: 0.0, max: 10.0, max_rate_per_s: 0.02, stuck_after_s: 600}
  inflow_m3h:  {node: "ns=2;s=Station.Inflow",  unit: m3/h, min: 0.0, max: 30000.0, stuck_after_s: 600}
  outflow_m3h: {node: "ns=2;s=Station.Outflow", unit: m3/h, min: 0.0, max: 30000.0, critical: false}
  pump1_power_kw: {node: "ns=2;s=Station.Pump1.Power",     unit: kW, min: 0.0, max: 150.0}
  pump1_freq_hz:  {node: "ns=2;s=Station.Pump1.Frequency", unit: Hz, min: 0.0, max: 55.0}
  pump1_online:   {node: "ns=2;s=Station.Pump1.Online"}
  pump1_alarm:    {node: "ns=2;s=Station.Pump1.Alarm", critical: false}
  pump2_power_kw: {node: "ns=2;s=Station.Pump2.Power",     unit: kW, min: 0.0, max: 150.0}
  pump2_freq_hz:  {node: "ns=2;s=Station.Pump2.Frequency", unit: Hz, min: 0.0, max: 55.0}
  pump2_online:   {node: "ns=2;s=Station.Pump2.Online"}
  pump2_alarm:    {node: "ns=2;s=Station.Pump2.Alarm", critical: false}
  pump3_power_kw: {node: "ns=2;s=Station.Pump3.Power",     unit: kW, min: 0.0, max: 150.0}
  pump3_freq_hz:  {node: "ns=2;s=Station.Pump3.Frequency", unit: Hz, min: 0.0, max: 55.0}
  pump3_online:   {node: "ns=2;s=Station.Pump3.Online"}
  pump3_alarm:    {node: "ns=2;s=Station.Pump3.Alarm", critical: false}
  pump4_power_kw: {node: "ns=2;s=Station.Pump4.Power",     unit: kW, min: 0.0, max: 150.0}
  pump4_freq_hz:  {node: "ns=2;s=Station.Pump4.Frequency", unit: Hz, min: 0.0, max: 55.0}
  pump4_online:   {node: "ns=2;s=Station.Pump4.Online"}
  pump4_alarm:    {node: "ns=2;s=Station.Pump4.Alarm", critical: false}
  pump5_power_kw: {node: "ns=2;s=Station.Pump5.Power",     unit: kW, min: 0.0, max: 150.0}
  pump5_freq_hz:  {node: "ns=2;s=Station.Pump5.Frequency", unit: Hz, min: 0.0, max: 55.0}
  pump5_online:   {node: "ns=2;s=Station.Pump5.Online"}
  pump5_alarm:    {node: "ns=2;s=Station.Pump5.Alarm", critical: false}

setpoints:
  pump1_power_frac: {node: "ns=2;s=Station.Pump1.PowerSetpoint"}
  pump1_freq_hz:    {node: "ns=2;s=Station.Pump1.FrequencySetpoint"}
  pump2_power_frac: {node: "ns=2;s=Station.Pump2.PowerSetpoint"}
  pump2_freq_hz:    {node: "ns=2;s=Station.Pump2.FrequencySetpoint"}
  pump3_power_frac: {node: "ns=2;s=Station.Pump3.PowerSetpoint"}
  pump3_freq_hz:    {node: "ns=2;s=Station.Pump3.FrequencySetpoint"}
  pump4_power_frac: {node: "ns=2;s=Station.Pump4.PowerSetpoint"}
  pump4_freq_hz:    {node: "ns=2;s=Station.Pump4.FrequencySetpoint"}
  pump5_power_frac: {node: "ns=2;s=Station.Pump5.PowerSetpoint"}
  pump5_freq_hz:    {node: "ns=2;s=Station.Pump5.FrequencySetpoint"}

safety:                       # wetwell.control.safety.SafetyLimits
  guard_level_m: 7.0          # the rule control takes over at 7.0 m, below the 7.2 m alarm
  guard_release_m: 0.3
  guard_look_ahead: off       # or command: also act on the level the command about to be sent would
                              # leave a step later (rise: at the last step's rise); docs/service.md
  max_delta_frac: 0.5         # policy power change per step [-]
  max_delta_hz: 10.0          # policy frequency change per step [Hz]
  max_act_s: 1.0              # a policy slower than this [s] is overruled
  recovery_steps: 2
