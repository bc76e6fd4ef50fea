# Built-in scenario paper-a. Table 1 of the paper: pipe and collar properties, inertias,
# friction factors; reference (66): 0 -> 120 rpm at 20 s, -> 60 rpm at 60 s, 10 s mollifier ramps.
name: paper-a
description: >-
  Scenario A, free drillstring: MD 1500 m (Figure 6's caption; the text says 1400 m) lies in the vertical part of the S-well, so, as in the paper, side-force friction is left out altogether (no friction block).
string:
  sections:
    - {length_m: 1370, area_m2: 0.005, polar_moment_m4: 2.28e-5, shear_modulus_pa: 6.1e10, density_kg_m3: 7850}   # drill pipe
    - {length_m: 130, area_m2: 0.0229, polar_moment_m4: 1.49e-4, shear_modulus_pa: 6.7e10, density_kg_m3: 7850} # collar
  top_drive_inertia_kgm2: 2900
  bha_inertia_kgm2: 152.9
  # Not in Table 1: light viscous damping, so an undisturbed torsional mode rings for tens of seconds.
  damping_per_s: 0.05
grid:
  cells: 500             # as in the paper
reference:
  - {at_s: 20, to_rpm: 120, ramp_s: 10}
  - {at_s: 60, to_rpm: 60, ramp_s: 10}
duration_s: 100
control_period_s: 0.01
actuator:
  torque_limit_nm: 30000
controller:
  name: stiff_pi
