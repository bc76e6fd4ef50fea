# The example ECU gated like a law, next to the bench's own stiff PI (its gains), on
# scenarios A and B: each external:example case runs the plant node alone on a loopback
# relay of its own, and the bench starts the ECU on it (the command runs in this folder):
#   drillbench campaign examples/external_ecu/campaign.yaml
name: example_ecu
description: The example ECU (a stiff PI over python-can) against the bench's stiff_pi.
matrix:
  scenario: [paper-a, paper-b]
  controller: [external:example, stiff_pi]
ecus:
  example:
    command: ["{python}", ecu.py, --interface, "{interface}", --channel, "{channel}"]
    exit_timeout_s: 10
defaults:
  bus: remote
  duration_s: 40
  timeout_s: 600
  profile_hz: 1
criteria:
  peak_torque_nm: {max: 30000}
  residual_osc_rpm: {max: 10}
overrides:
  - match: {scenario: paper-b}   # the stiff PI sticks and slips on B: its known failure
    criteria: {residual_osc_rpm: null}
