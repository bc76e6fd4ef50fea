# Built-in campaign `paper`: the paper's comparison (section VIII, Figures 6-8) as a test.
# The three scenarios x every controller, in lockstep on an in-process bus of their own.
#
# The proposed laws (ztorque_ff, mid, recursive) run with the switching-mode disturbance
# rejection where there is friction, with bench.campaign.compare's scenario-C adjustments (as the
# paper: "we have low-pass filtered the control input"); the industry baselines (stiff_pi,
# softtorque, ztorque) run as a rig has them, without it (section VIII-D: "the basic
# ZTorque controller ... does not mitigate stick-slip oscillations in the presence of
# significant friction"; the rejection is the paper's add-on).
#
# Criteria, from the paper's list (overshoot, residual oscillation, convergence time) and
# The run metrics' pass criteria: no stick-slip after the release, a residual oscillation below
# 5 rpm on every plateau, the motor within its 30 kN.m limit, and the set-point reached.
# Without friction the transient must also stay inside the 5 % settling band (no
# overshoot beyond it) and settle within 10 s of the ramp; with friction the release
# surge throws the BHA far past the set-point whatever the law does (docs/background/results.md, C),
# so the overshoot is not judged there and the speed must settle within 20 s (B) or 30 s
# (C: the paper notes "a considerable delay between the reference signal and the real
# state").
name: paper
description: >-
  The paper's three scenarios x every controller: its comparison with our numbers; the
  baselines it reports failing are expected failures (our own laws meet every criterion).
matrix:
  scenario: [paper-a, paper-b, paper-c]
  controller: [stiff_pi, softtorque, ztorque, ztorque_ff, mid, recursive]
defaults:
  clock: lockstep
  bus: virtual
  control_period_ms: 10
  duration_s: 100
  timeout_s: 300
  disturbance_rejection: auto
criteria:
  stick_slip_events: {max: 0}
  residual_osc_rpm: {max: 5}
  peak_torque_nm: {max: 30000}
  overshoot_pct: {max: 5}
  settling_time_s: {max: 10}
overrides:
  - match: {controller: [stiff_pi, softtorque, ztorque]}
    set: {disturbance_rejection: off}
  - match: {scenario: [paper-b, paper-c]}
    criteria: {overshoot_pct: null, settling_time_s: {max: 20}}
  - match: {scenario: paper-c}
    criteria: {settling_time_s: {max: 30}}
expect_fail:
  # The baselines the paper reports failing: PI laws "generate significant oscillations
  # when changing the set-points" and "cannot compensate the disturbance term d(t) and
  # avoid stick-slip" (section II-F); ZTorque without the feedforward rings after each
  # set-point change (Figure 6 a-b) and oscillates in B and C (sections VIII-B, C).
  - {controller: stiff_pi, reason: "industry baseline: set-point overshoot in A, stick-slip / residual oscillation with friction (paper II-F)"}
  - {controller: softtorque, reason: "industry baseline: set-point overshoot in A, residual oscillation with friction (paper II-F)"}
  - {controller: ztorque, reason: "baseline without feedforward: overshoot in A, residual oscillation in B and C (paper VIII-A to C)"}
