# Built-in campaign `latency`: the robustness map the paper's implementation section asks
# for (section IX): "bolt on implementations suffer from increased signal delay (between
# 5 and 50 ms) ... Rig networks typically operate at 10 to 100 ms".  Every controller on
# scenario B (friction; the proposed laws with the disturbance rejection, the baselines
# without, as in `paper`) with the command path (controller -> plant) delayed by 0-100 ms
# and its torque quantised by 0-1000 N.m (0: the frame's own 0.1 N.m; 100 N.m is 0.3 % of
# the 30 kN.m limit, 300 N.m 1 % (an 8-bit analog input), 1000 N.m 3 %).  In lockstep the
# latency counts in whole control periods (the plant applies a command from the first
# step after it arrives: 5 ms at a 10 ms period acts as 10 ms), hence the 10 ms grid.  `drillbench report` draws the
# map (residual oscillation over latency x quantisation, one panel per controller,
# failures crossed out) and the latency tolerance per controller.
name: latency
description: >-
  Latency 0-100 ms x torque quantisation for each controller on scenario B: where each
  law still meets the paper campaign's criteria.
matrix:
  scenario: [paper-b]
  controller: [stiff_pi, softtorque, ztorque, ztorque_ff, mid, recursive]
  latency_ms: [0, 10, 20, 30, 50, 100]
  torque_lsb_nm: [0, 100, 300, 1000]
defaults:
  clock: lockstep
  bus: virtual
  control_period_ms: 10
  duration_s: 100
  timeout_s: 300
  profile_hz: 1           # 144 logs: the 10 Hz string profile is most of a log's size
  disturbance_rejection: auto
criteria:
  stick_slip_events: {max: 0}
  residual_osc_rpm: {max: 5}
  peak_torque_nm: {max: 30000}
  settling_time_s: {max: 20}
overrides:
  - match: {controller: [stiff_pi, softtorque, ztorque]}
    set: {disturbance_rejection: off}
report:
  heatmaps:
    - {x: latency_ms, y: torque_lsb_nm, panel: controller, metric: residual_osc_rpm}
expect_fail:
  # The baselines fail B without any latency (see the paper campaign).
  - {controller: [stiff_pi, softtorque, ztorque], reason: "fails scenario B already without latency (paper campaign)"}
  # Our laws: the map as measured on this bench (drillbench campaign latency, 2026-12-21,
  # on the plant with its cell coupling), recorded so that a change which moves a limit
  # shows up (as a failure, or as an unexpected pass), never loosened to pass.
  - controller: ztorque_ff
    latency_ms: [20, 30, 50, 100]
    reason: "from two control periods of command delay the second plateau rings (19-20 rpm at 20 ms, 27-33 rpm at 30 ms, 32-128 rpm at 50-100 ms); 0.38 rpm at 10 ms"
  - controller: mid
    latency_ms: [20, 30, 50, 100]
    reason: "unstable from two control periods of delay (stick-slip, residual > 60 rpm)"
  - controller: mid
    latency_ms: [0, 10]
    torque_lsb_nm: 1000
    reason: "1000 N.m steps (3 % of the limit): residual 5.1 rpm at 0 ms, 12.2 rpm at 10 ms (0.3-0.6 rpm at 0-100 N.m, 4.1 rpm at 300 N.m)"
  - controller: recursive
    latency_ms: [30, 50, 100]
    reason: "residual 8.8-9.0 rpm at 30 ms (0.01-0.19 rpm up to 20 ms); stick-slip and divergence from 50 ms"
