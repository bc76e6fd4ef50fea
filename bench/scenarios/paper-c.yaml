# Built-in scenario paper-c. Table 1 of the paper: pipe and collar properties, inertias,
# friction factors; reference (66): 0 -> 120 rpm at 20 s, -> 60 rpm at 60 s, 10 s mollifier ramps.
name: paper-c
description: >-
  Scenario C, the complete S-shaped well: MD 3200 m (the text; Figure 8's caption says 2000 m, which is where the paper's quoted 0.71 s transport delay fits, but would not reach the drop section).
string:
  sections:
    - {length_m: 3070, area_m2: 0.005, polar_moment_m4: 2.28e-5, shear_modulus_pa: 6.1e10, density_kg_m3: 7850}   # drill pipe
    - {length_m: 130, area_m2: 0.0229, polar_moment_m4: 1.49e-4, shear_modulus_pa: 6.7e10, density_kg_m3: 7850} # collar
  top_drive_inertia_kgm2: 2900
  bha_inertia_kgm2: 152.9
  # Not in Table 1: light viscous damping, so an undisturbed torsional mode rings for tens of seconds.
  damping_per_s: 0.05
friction:
  mu_static: 0.45
  mu_kinetic: 0.28
  omega_c_rad_s: 1.5     # as printed in Table 1
  survey: paper_s_well.csv
  mud_density_kg_m3: 1200
grid:
  cells: 500             # as in the paper
reference:
  - {at_s: 20, to_rpm: 120, ramp_s: 10}
  - {at_s: 60, to_rpm: 60, ramp_s: 10}
duration_s: 100
control_period_s: 0.01
actuator:
  torque_limit_nm: 30000
# The paper's own adjustment for C ("we have low-pass filtered the control input"): MID's
# feedback through a 0.5 Hz low-pass, so that the release surge does not drive its
# derivative terms into the torque limit.  It is this file's, not the law's: change or
# drop it here (`drillbench compare` and the campaigns run MID with this block, the other
# laws with their defaults).
controller:
  name: mid
  disturbance_rejection: true
  feedback_lowpass_hz: 0.5
