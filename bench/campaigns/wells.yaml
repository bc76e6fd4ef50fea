# Built-in campaign `wells`: every law, with and without the switching-mode disturbance
# rejection, on 60 generated wells that nobody tuned them for (bench/campaign/population.py:
# vertical, J, S, horizontal and extended-reach wells of 1000-6000 m, strings of 2-4
# sections, friction, mud, drives; docs/background/population.md has the distributions,
# the success rate per law and where each fails).  The wells are written once per seed to
# logs/populations/population-v2-seed1-n60/ as ordinary scenario files: any case reruns by
# hand, e.g.
#   drillbench simulate logs/populations/population-v2-seed1-n60/well-017.yaml \
#     --controller mid --set controller.disturbance_rejection=true
# `drillbench campaign wells --seed 7` draws another population of the same size.
#
# Each well runs for its own duration: the paper's time plan (changes at 20 and 60 s,
# 10 s ramps, 100 s) stretched so that each plateau holds six periods of the string's
# first torsional mode, as the paper's does on its own string (the rule and its numbers
# are in each well file's header; docs/background/population.md "The time plan").
#
# Every law runs with its defaults.  The criteria are the pass (no stick-slip event, less
# than 5 rpm peak-to-peak on each plateau, the plateau's mean within 5 rpm of the plan: a
# bit that never breaks free has no oscillation either) and the drive's effort: at the
# torque limit at most a tenth of the run (the break and the release may sit there for a
# few seconds; chatter at the limit does not), the motor torque above 1 Hz on each
# plateau's last 10 s at most 10 kN.m peak-to-peak (a drive that absorbs the string's
# 1-3 Hz ringing moves its inertia by a few kN.m; more is shaking the gearbox), and its
# rate of change at most 300 kN.m/s RMS over the run (a VFD slews its full torque in
# about 0.1 s; a law that does so all the time is chattering).  No expected failures: the summary is the
# success rate, the exit status 1 when any case fails.
#
# Cost: 720 cases of 100-155 s simulated, 878 s on 2 workers of a 2-core machine;
# docs/background/population.md has the rates of seed 1 and of seed 2 (--seed 2).
name: wells
description: >-
  Every law with and without the disturbance rejection on 60 generated wells: the
  success rate per law, with the torque-effort criteria.
matrix:
  scenario: {population: {seed: 1, wells: 60}}
  controller: [stiff_pi, softtorque, ztorque, ztorque_ff, mid, recursive]
  disturbance_rejection: [off, on]
defaults:
  clock: lockstep
  bus: none             # the bus-less loop (the frames' encoding kept): the physics, not the bus
  timeout_s: 900
  profile_hz: 0
criteria:
  stick_slip_events: {max: 0}
  residual_osc_rpm: {max: 5}
  plateau_offset_rpm: {max: 5}
  torque_limit_fraction: {max: 0.1}
  torque_hf_pp_nm: {max: 10000}
  torque_rate_rms_nm_s: {max: 300000}
